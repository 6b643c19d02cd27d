"""`oprl label --interactive`: a person (or ``--oracle``) answers pairs at a terminal prompt.

* :mod:`.session`: the session logic (labels file, pair sources, actions), no terminal I/O;
* :mod:`.terminal`: the controlling terminal (keys from ``/dev/tty``, inline images);
* :mod:`.live`: live active learning (refit after each answer, speculative next queries).

:func:`run_interactive` wires them together for the CLI.
"""

from __future__ import annotations

import os
import threading
import time
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from oprl_cli.errors import OprlError


class RenderCache:
    """Renders pairs on one background thread, ahead of time; keeps the last few.

    One thread does all rendering (MuJoCo's GL context belongs to the thread that made it).
    ``want_gif`` also encodes the GIF in the background (for protocols that need it).
    """

    def __init__(self, ds, size: int = 240, fps: float = 12.0, kind: str | None = None,
                 want_gif: bool = True, keep: int = 12, prepare=None):
        from oprl_cli.render import renderer_for

        self.ds, self.size, self.fps = ds, size, fps
        self.renderer = renderer_for(ds, size, kind)
        self.want_gif = want_gif
        self.prepare = prepare  # called on each PairRender in the worker (pre-encoding)
        self.keep = keep
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="oprl-render")
        self._lock = threading.Lock()
        self._cache: OrderedDict = OrderedDict()

    def _render(self, key):
        from oprl_cli.render import render_pair

        sa, sb, ln = key
        pr = render_pair(self.ds, sa, sb, ln, self.size, self.fps, renderer=self.renderer)
        if self.want_gif:
            pr.gif  # noqa: B018 - encode now, off the critical path
        if self.prepare is not None:
            self.prepare(pr)
        return pr

    def future(self, pair) -> Future:
        key = (int(pair.start_a), int(pair.start_b), int(pair.length))
        with self._lock:
            f = self._cache.get(key)
            if f is None:
                f = self._pool.submit(self._render, key)
                self._cache[key] = f
                while len(self._cache) > self.keep:
                    self._cache.popitem(last=False)
            else:
                self._cache.move_to_end(key)
            return f

    def prefetch(self, pairs) -> None:
        for p in pairs:
            self.future(p)

    def lazy(self, pair):
        f = self.future(pair)
        return lambda: f.result()

    def close(self):
        self._pool.shutdown(wait=True, cancel_futures=True)


@dataclass
class InteractiveOptions:
    """What ``oprl label --interactive`` was asked (see cli/label.py for the option texts)."""

    queries: str | None = None  # queries file (static mode)
    output: str | None = None
    active: str | None = None  # pool (live active learning)
    model: str | None = None
    acq: str = "ensem-dis"
    n: int = 20
    epochs: int = 1
    seed: int = 0
    viewer: str | None = None
    images: str | None = None  # protocol override; "none" for --no-images
    gif_dir: str | None = None
    size: int = 240
    fps: float = 12.0
    oracle: object | None = None  # TeacherConfig when a simulated teacher answers
    think_s: float = 0.0
    speculate: bool = True
    latency_log: str | None = None
    tty: str | None = None
    force: bool = False  # replace the labels file (under its lock) instead of appending
    extra: dict = field(default_factory=dict)


@dataclass
class Outcome:
    path: Path
    status: str  # done | quit
    answered_now: int
    total_labels: int
    latencies: list


def _title(ds, mode: str) -> str:
    name = (ds.meta or {}).get("task") or (ds.meta or {}).get("name") or "dataset"
    return f"oprl label \u00b7 {name} \u00b7 {mode}"


def run_interactive(opt: InteractiveOptions, log=None) -> Outcome:
    """Run a labelling session; returns where the labels are and how it ended. The labels file
    is locked for the session (:func:`oprl_cli.locking.labels_lock`): a second session on it
    fails at once."""
    from oprl_cli.locking import labels_lock

    src = opt.active or opt.queries
    if not opt.output and not src:
        return _run_interactive(opt, log)
    out = Path(opt.output) if opt.output else \
        _default_out(src, "live-labels" if opt.active else "labels")
    with labels_lock(out):  # --force replaces the file only under the lock (LabelStore)
        return _run_interactive(opt, log)


def _run_interactive(opt: InteractiveOptions, log=None) -> Outcome:
    from oprl_cli.formats.common import Provenance
    from oprl_cli.interactive.session import (HeadlessUI, LabelStore, OracleAnswerer, Pair,
                                              Session, StaticSource, human_teacher, run_session)
    from oprl_cli.interactive.terminal import acquisition_phrase
    from oprl_cli.reward.pool import load_dataset_checked

    log = log or (lambda s: None)
    if opt.n < 1:
        raise OprlError(f"-n must be at least 1, got {opt.n}")
    if opt.size < 32 or opt.size > 2048:
        raise OprlError(f"--size must be between 32 and 2048 pixels, got {opt.size}")

    # ---- what is asked ----
    live = None
    if opt.active:
        from oprl_cli.formats.pool import read_pool

        pool = read_pool(opt.active)
        ds, ds_path = load_dataset_checked(pool.dataset, pool.dataset_sha256, near=opt.active)
        from oprl_cli.reward.pool import check_pool_dataset

        check_pool_dataset(pool, ds)
        out = Path(opt.output) if opt.output else _default_out(opt.active, "live-labels")
        prov = Provenance.make([opt.active] + ([opt.model] if opt.model else []), seed=opt.seed)
        store = LabelStore(out, pool.dataset, pool.dataset_sha256, pool.sha256 or None, prov,
                           replace=opt.force)
        live = _live_source(opt, ds, pool, store, log)
        source = live
        mode = f"live {opt.acq}"
        about = acquisition_phrase(opt.acq)
    else:
        from oprl_cli.formats.queries import read_queries

        q = read_queries(opt.queries)
        ds, ds_path = load_dataset_checked(q.dataset, q.dataset_sha256, near=opt.queries)
        for i in range(len(q)):
            if q.start_a[i] + q.length[i] > len(ds) or q.start_b[i] + q.length[i] > len(ds):
                raise OprlError(f"{opt.queries}: query {i} reaches past the end of the dataset "
                                f"({len(ds)} rows)")
        out = Path(opt.output) if opt.output else _default_out(opt.queries, "labels")
        prov = Provenance.make([opt.queries], seed=opt.seed)
        store = LabelStore(out, q.dataset, q.dataset_sha256, q.pool_sha256 or None, prov,
                           replace=opt.force)
        pairs = [Pair(int(q.start_a[i]), int(q.start_b[i]), int(q.length[i]),
                      int(q.pair_index[i]), float(q.score[i])) for i in range(len(q))]
        source = StaticSource(pairs)
        mode = f"{len(q)} queries"
        about = acquisition_phrase(q.acquisition, live=False)
    teacher = opt.oracle.describe() if opt.oracle is not None else human_teacher()
    session = Session(store, source, teacher)
    p = session.progress()
    if session.done:
        log(f"{out}: all {p.total} pairs are answered already; nothing to ask")
        if live is not None:
            live.close()
        return Outcome(out, "done", 0, len(store.labels), [])
    if p.done:
        log(f"resuming {out}: {p.done} of {p.total} pairs already answered")

    # ---- who answers, where it is shown ----
    tty = None
    tty_path = opt.tty or os.environ.get("OPRL_TTY") or None
    if tty_path == "none":  # explicitly no terminal (tests, batch oracle runs)
        if opt.oracle is None:
            raise OprlError("OPRL_TTY=none: no terminal to read a person's keys from; unset it, "
                            "or use --oracle for a simulated teacher")
    elif opt.oracle is None or tty_path or _has_tty():
        from oprl_cli.interactive.terminal import Tty

        try:
            tty = Tty(tty_path)
        except OprlError:
            if opt.oracle is None:
                raise
            tty = None
    latencies: list = []
    status = "done"
    cache = None
    ui = None
    try:
        if tty is not None:
            from oprl_cli.interactive.terminal import TerminalUI, detect_protocol

            with tty:
                proto = opt.images or detect_protocol(tty)
                ui = TerminalUI(tty, proto, opt.fps, opt.gif_dir, opt.viewer,
                                _title(ds, mode).rsplit(" \u00b7 ", 1)[0],
                                keep_gifs=bool(opt.gif_dir), about=about, live=live is not None)
                cache = RenderCache(ds, opt.size, opt.fps,
                                    want_gif=proto in ("iterm", "none", "blocks") or
                                    bool(opt.viewer or opt.gif_dir), prepare=ui.prepare)
                if live is not None:
                    live.spec.on_ready = lambda st: cache.prefetch([live.learner.pair(st.pair)])
                answerer = None if opt.oracle is None else \
                    OracleAnswerer(ds, opt.oracle, opt.seed, opt.think_s, ui=ui)
                ui.start()
                try:
                    status = run_session(session, ui, answerer, render_for=cache.lazy,
                                         prefetch=cache.prefetch,
                                         on_shown=lambda p, s: latencies.append(s))
                finally:
                    ui.close()
        else:
            ui = HeadlessUI()
            answerer = OracleAnswerer(ds, opt.oracle, opt.seed, opt.think_s, ui=None)
            status = run_session(session, ui, answerer, _title(ds, mode),
                                 on_shown=lambda p, s: latencies.append(s))
    finally:
        if cache is not None:
            cache.close()
        if live is not None:
            live.close()
        if tty is not None:
            tty.close()
        if opt.latency_log:
            import json

            with open(opt.latency_log, "w") as f:
                json.dump({"latencies_s": latencies,
                           "speculation_waits_s": live.spec.waits if live else [],
                           "speculation_hits": live.spec.hits if live else 0,
                           "refits": live.learner.refits if live else 0,
                           "transitions_s": live.learner.timings if live else [],
                           "shown": live.shown if live else []}, f)
    p = session.progress()
    return Outcome(out, status, session.answered_now, len(store.labels), latencies)


def _has_tty() -> bool:
    try:
        fd = os.open("/dev/tty", os.O_RDWR | os.O_NOCTTY)
    except OSError:
        return False
    os.close(fd)
    return True


def _default_out(src: str, tag: str) -> Path:
    from oprl_cli.paths import derive_output

    # the default name is stable (not numbered), so re-running resumes the same file
    return derive_output(None, src, tag, force=True)


def _live_source(opt: InteractiveOptions, ds, pool, store, log):
    from oprl_cli.formats.common import sha256_file
    from oprl_cli.interactive.live import (ActiveSource, LiveLearner, Speculator,
                                           labels_slice, open_live_session, session_settings)
    from oprl_cli.reward.pool import check_labels_for_pool

    model = None
    model_sha = None
    if opt.model:
        from oprl_cli.reward.model import load_reward_model

        model = load_reward_model(opt.model)
        model_sha = sha256_file(opt.model)
        from oprl_cli.checks import check_model_fits

        check_model_fits(model, ds, str(opt.model))
    if opt.epochs < 0:
        raise OprlError(f"--epochs must be >= 0, got {opt.epochs}")
    if len(store.labels):
        check_labels_for_pool(pool, store.labels, str(store.path))
    learner = LiveLearner(ds, pool, opt.acq, model, opt.seed, opt.epochs,
                          dataset_ref=pool.dataset, dataset_sha256=pool.dataset_sha256)
    settings = session_settings(pool, opt.model, model_sha, opt.acq, opt.seed, opt.epochs)
    first, resumed = open_live_session(store, settings)
    base = labels_slice(store.labels, slice(0, first))
    if resumed:
        rest = labels_slice(store.labels, slice(first, None))
        t0 = time.perf_counter()
        state = learner.replay(base, rest)
        log(f"live session resumed: replayed {len(rest)} answers in "
            f"{time.perf_counter() - t0:.1f} s to rebuild the model")
    else:
        state = learner.initial(base)
    if state.pair is None:
        raise OprlError(f"{opt.active}: every candidate pair has been asked already; make a "
                        "bigger pool (`oprl pool --pairs`)")
    spec = Speculator(learner, enabled=opt.speculate)
    return ActiveSource(learner, spec, opt.n, first, state)


# ---- glue for `oprl label --interactive` (options are declared in cli/label.py) -----------------

def label_interactive(*, queries: str | None, output, active: str | None, model: str | None,
                      acq: str, n: int, viewer: str | None, no_images: bool,
                      images: str | None, gif_dir, size: int, fps: float, think_s: float,
                      epochs: int, speculate: bool, teacher, seed: int, force: bool,
                      as_json: bool, latency_log: str | None = None) -> None:
    """Run ``oprl label --interactive``; prints the labels path on stdout when done."""
    from oprl_cli.cli.common import emit, log, read_input_path
    from oprl_cli.interactive.terminal import PROTOCOLS, Terminated

    if images is not None and images not in PROTOCOLS:
        raise OprlError(f"unknown --images '{images}'; use one of {', '.join(PROTOCOLS)}")
    if no_images:
        images = "none"
    if think_s < 0:
        raise OprlError(f"--think-s must be >= 0, got {think_s}")
    if fps <= 0:
        raise OprlError(f"--fps must be positive, got {fps}")
    if active:
        if queries not in (None, "-"):
            raise OprlError("pass either QUERIES or --active POOL, not both (with --active the "
                            "queries are chosen live from the pool)")
        src = None
    else:
        if model:
            raise OprlError("--model is for live active learning; add --active POOL")
        src = read_input_path(queries, "queries file")
    out = Path(output) if output else None
    opt = InteractiveOptions(queries=src, output=str(out) if out else None, active=active,
                             model=model, acq=acq, n=n, epochs=epochs, seed=seed, viewer=viewer,
                             images=images, gif_dir=str(gif_dir) if gif_dir else None,
                             size=size, fps=fps, oracle=teacher, think_s=think_s,
                             speculate=speculate, latency_log=latency_log, force=force)
    try:
        res = run_interactive(opt, log)
    except KeyboardInterrupt:
        log("interrupted: every answer given so far is saved")
        raise
    except Terminated as e:
        log(f"terminated ({e}): every answer given so far is saved")
        raise SystemExit(143)
    lat = res.latencies
    extra = ""
    if active and lat:
        import numpy as np

        extra = (f"; answer -> next pair on screen: p50 {np.percentile(lat, 50):.3f} s, "
                 f"p95 {np.percentile(lat, 95):.3f} s")
    n = res.answered_now
    log(f"{'quit' if res.status == 'quit' else 'done'}: {n} answer{'s' if n != 1 else ''} this "
        f"run, {res.total_labels} labels in {res.path}{extra}")
    emit(res.path, as_json, added=res.answered_now, labels=res.total_labels, status=res.status)
