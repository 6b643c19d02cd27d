"""`oprl label --interactive`: a person (or ``--oracle``) answers pairs at a terminal prompt.

* :mod:`.session`: the session logic (labels file, pair sources, actions), no terminal I/O;
* :mod:`.terminal`: the controlling terminal (keys from ``/dev/tty``, inline images);
* :mod:`.live`: live active learning (refit after each answer, speculative next queries);
* :mod:`.inputs`: what is asked (queries file or pool, model), read and checked for both faces.

:func:`run_interactive` wires them together for the CLI. `oprl --help` imports this package
(cli/label.py reads :mod:`.options`), so the modules above load inside the functions that start a
session, not at the top.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from oprl_cli.cli.common import emit, log, read_input_path
from oprl_cli.errors import OprlError
from oprl_cli.formats.common import Provenance
from oprl_cli.locking import labels_lock
from oprl_cli.paths import derive_output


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


def dataset_name(ds) -> str:
    """The name a session's title shows: the dataset's task, else its name."""
    return (ds.meta or {}).get("task") or (ds.meta or {}).get("name") or "dataset"


def default_out(src: str, tag: str) -> Path:
    """The labels file next to ``src`` when no ``-o`` is given."""
    # the default name is stable (not numbered), so re-running resumes the same file
    return derive_output(None, src, tag, force=True)


def check_n_and_size(n: int, size: int) -> None:
    """-n (pairs to ask) and --size (panel pixels), for the terminal and the page alike."""
    if n < 1:
        raise OprlError(f"-n must be at least 1, got {n}")
    if size < 32 or size > 2048:
        raise OprlError(f"--size must be between 32 and 2048 pixels, got {size}")


def queries_input(queries: str | None, active: str | None, model: str | None) -> str | None:
    """The queries file a session asks (None with --active POOL, where pairs are chosen live);
    QUERIES and --active together, or --model without --active, are errors."""
    if active:
        if queries not in (None, "-"):
            raise OprlError("pass either QUERIES or --active POOL, not both (with --active the "
                            "queries are chosen live from the pool)")
        return None
    if model:
        raise OprlError("--model is for live active learning; add --active POOL")
    return read_input_path(queries, "queries file")


def _title(ds, mode: str) -> str:
    return f"oprl label \u00b7 {dataset_name(ds)} \u00b7 {mode}"


def run_interactive(opt: InteractiveOptions, log=None) -> Outcome:
    """Run a labelling session; returns where the labels are and how it ended. The labels file
    is locked for the session (:func:`oprl_cli.locking.labels_lock`): a second session on it
    fails at once."""
    src = opt.active or opt.queries
    if not opt.output and not src:
        return _run_interactive(opt, log)
    out = Path(opt.output) if opt.output else \
        default_out(src, "live-labels" if opt.active else "labels")
    with labels_lock(out):  # --force replaces the file only under the lock (LabelStore)
        return _run_interactive(opt, log)


@dataclass
class _Asked:
    """What a session asks: the labels file, the pair source and how the title describes it."""

    store: object  # LabelStore
    source: object  # StaticSource | ActiveSource
    live: object | None  # the ActiveSource in live mode
    ds: object
    mode: str
    about: str


def _open_asked(opt: InteractiveOptions, log) -> _Asked:
    # the session modules load here, not at the top: `oprl --help` imports this package
    # (cli/label.py reads .options), and they are not needed until a session starts
    from oprl_cli.interactive.inputs import live_source, open_pool, open_queries
    from oprl_cli.interactive.session import LabelStore, StaticSource
    from oprl_cli.interactive.terminal import acquisition_phrase

    if opt.active:
        pool, ds, _ = open_pool(opt.active)
        out = Path(opt.output) if opt.output else default_out(opt.active, "live-labels")
        prov = Provenance.make([opt.active] + ([opt.model] if opt.model else []), seed=opt.seed)
        store = LabelStore(out, pool.dataset, pool.dataset_sha256, pool.sha256 or None, prov,
                           replace=opt.force)
        live = live_source(opt, ds, pool, store, log)
        return _Asked(store, live, live, ds, f"live {opt.acq}", acquisition_phrase(opt.acq))
    q, ds, _, pairs = open_queries(opt.queries)
    out = Path(opt.output) if opt.output else default_out(opt.queries, "labels")
    prov = Provenance.make([opt.queries], seed=opt.seed)
    store = LabelStore(out, q.dataset, q.dataset_sha256, q.pool_sha256 or None, prov,
                       replace=opt.force)
    return _Asked(store, StaticSource(pairs), None, ds, f"{len(q)} queries",
                  acquisition_phrase(q.acquisition, live=False))


def _open_tty(opt: InteractiveOptions):
    """The controlling terminal a person answers at, or None when a simulated teacher answers
    without one."""
    from oprl_cli.interactive.terminal import Tty  # lazy: see _open_asked

    tty_path = opt.tty or os.environ.get("OPRL_TTY") or None
    if tty_path == "none":  # explicitly no terminal (tests, batch oracle runs)
        if opt.oracle is None:
            raise OprlError("OPRL_TTY=none: no terminal to read a person's keys from; unset it, "
                            "or use --oracle for a simulated teacher")
        return None
    if not (opt.oracle is None or tty_path or _has_tty()):
        return None
    try:
        return Tty(tty_path)
    except OprlError:
        if opt.oracle is None:
            raise
        return None


def _run_at_terminal(opt: InteractiveOptions, asked: _Asked, session, tty, on_shown,
                     caches: list) -> str:
    """Show the pairs at the terminal (images inline or in a viewer) until done or quit."""
    from oprl_cli.interactive.session import OracleAnswerer, run_session  # lazy: see _open_asked
    from oprl_cli.interactive.terminal import RenderCache, TerminalUI, detect_protocol

    ds, live = asked.ds, asked.live
    with tty:
        proto = opt.images or detect_protocol(tty)
        ui = TerminalUI(tty, proto, opt.fps, opt.gif_dir, opt.viewer,
                        _title(ds, asked.mode).rsplit(" \u00b7 ", 1)[0],
                        keep_gifs=bool(opt.gif_dir), about=asked.about, live=live is not None)
        cache = RenderCache(ds, opt.size, opt.fps,
                            want_gif=proto in ("iterm", "none", "blocks") or
                            bool(opt.viewer or opt.gif_dir), prepare=ui.prepare)
        caches.append(cache)
        if live is not None:
            live.spec.on_ready = lambda st: cache.prefetch([live.learner.pair(st.pair)])
        answerer = None if opt.oracle is None else \
            OracleAnswerer(ds, opt.oracle, opt.seed, opt.think_s, ui=ui)
        ui.start()
        try:
            return run_session(session, ui, answerer, render_for=cache.lazy,
                               prefetch=cache.prefetch, on_shown=on_shown)
        finally:
            ui.close()


def _run_headless(opt: InteractiveOptions, asked: _Asked, session, on_shown) -> str:
    """A simulated teacher answers with no terminal."""
    from oprl_cli.interactive.session import HeadlessUI, OracleAnswerer, run_session  # lazy

    answerer = OracleAnswerer(asked.ds, opt.oracle, opt.seed, opt.think_s, ui=None)
    return run_session(session, HeadlessUI(), answerer, _title(asked.ds, asked.mode),
                       on_shown=on_shown)


def _write_latency_log(path: str, latencies: list, live) -> None:
    with open(path, "w") as f:
        json.dump({"latencies_s": latencies,
                   "speculation_waits_s": live.spec.waits if live else [],
                   "speculation_hits": live.spec.hits if live else 0,
                   "refits": live.learner.refits if live else 0,
                   "transitions_s": live.learner.timings if live else [],
                   "shown": live.shown if live else []}, f)


def _run_interactive(opt: InteractiveOptions, log=None) -> Outcome:
    from oprl_cli.interactive.session import Session, human_teacher  # lazy: see _open_asked

    log = log or (lambda s: None)
    check_n_and_size(opt.n, opt.size)
    asked = _open_asked(opt, log)
    store, live, out = asked.store, asked.live, asked.store.path
    teacher = opt.oracle.describe() if opt.oracle is not None else human_teacher()
    session = Session(store, asked.source, teacher)
    p = session.progress()
    if session.done:
        log(f"{out}: all {p.total} pairs are answered already; nothing to ask")
        if live is not None:
            live.close()
        return Outcome(out, "done", 0, len(store.labels), [])
    if p.done:
        log(f"resuming {out}: {p.done} of {p.total} pairs already answered")

    tty = _open_tty(opt)
    latencies: list = []
    caches: list = []
    try:
        if tty is not None:
            status = _run_at_terminal(opt, asked, session, tty,
                                      lambda p, s: latencies.append(s), caches)
        else:
            status = _run_headless(opt, asked, session, lambda p, s: latencies.append(s))
    finally:
        for cache in caches:
            cache.close()
        if live is not None:
            live.close()
        if tty is not None:
            tty.close()
        if opt.latency_log:
            _write_latency_log(opt.latency_log, latencies, live)
    return Outcome(out, status, session.answered_now, len(store.labels), latencies)


def _has_tty() -> bool:
    try:
        fd = os.open("/dev/tty", os.O_RDWR | os.O_NOCTTY)
    except OSError:
        return False
    os.close(fd)
    return True


# ---- glue for `oprl label --interactive` (options are declared in cli/label.py) -----------------

def label_interactive(*, queries: str | None, output, active: str | None, model: str | None,
                      acq: str, n: int, viewer: str | None, no_images: bool,
                      images: str | None, gif_dir, size: int, fps: float, think_s: float,
                      epochs: int, speculate: bool, teacher, seed: int, force: bool,
                      as_json: bool, latency_log: str | None = None) -> None:
    """Run ``oprl label --interactive``; prints the labels path on stdout when done."""
    from oprl_cli.interactive.terminal import PROTOCOLS, Terminated  # lazy: see _open_asked

    if images is not None and images not in PROTOCOLS:
        raise OprlError(f"unknown --images '{images}'; use one of {', '.join(PROTOCOLS)}")
    if no_images:
        images = "none"
    if think_s < 0:
        raise OprlError(f"--think-s must be >= 0, got {think_s}")
    if fps <= 0:
        raise OprlError(f"--fps must be positive, got {fps}")
    src = queries_input(queries, active, model)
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
        extra = (f"; answer -> next pair on screen: p50 {np.percentile(lat, 50):.3f} s, "
                 f"p95 {np.percentile(lat, 95):.3f} s")
    n = res.answered_now
    log(f"{'quit' if res.status == 'quit' else 'done'}: {n} answer{'s' if n != 1 else ''} this "
        f"run, {res.total_labels} labels in {res.path}{extra}")
    emit(res.path, as_json, added=res.answered_now, labels=res.total_labels, status=res.status)
