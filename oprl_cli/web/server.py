"""`oprl label --serve`: the labelling page for one person or a crowd, served by uvicorn.

:func:`serve` takes the labels file's lock (a second server on the same file exits 2), builds
the :class:`~oprl_cli.interactive.hub.Hub` (static queries or live active learning on a pool),
binds the socket, prints ``url: http://HOST:PORT/`` on stderr and serves until every pair is
answered or Ctrl-C; then the labels file's path is printed on stdout.
"""

from __future__ import annotations

import ipaddress
import secrets
import socket
import sys
import threading
import time
import types
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from oprl_cli.errors import OprlError
from oprl_cli.formats.common import Provenance
from oprl_cli.formats.labels import read_labels
from oprl_cli.interactive import check_n_and_size, dataset_name, default_out
from oprl_cli.interactive.hub import Hub, RankedPicker, SequentialPicker, StaticPicker
from oprl_cli.interactive.inputs import (check_epochs, live_source, open_model, open_pool,
                                         open_queries)
from oprl_cli.interactive.live import LiveLearner, open_live_session, session_settings
from oprl_cli.interactive.session import LabelStore
from oprl_cli.locking import labels_lock
from oprl_cli.reward.pool import check_labels_for_pool
from oprl_cli.web.app import NAME_RE, WebConfig, build_app, render_markdown
from oprl_cli.web.media import MediaCache


@dataclass
class ServeOptions:
    queries: str | None = None
    output: str | None = None
    active: str | None = None
    model: str | None = None
    acq: str = "ensem-dis"
    n: int = 20
    epochs: int = 1
    seed: int = 0
    size: int = 240
    fps: float = 12.0
    host: str = "127.0.0.1"
    port: int = 0
    annotators: list = field(default_factory=list)
    per_pair: int = 1
    gold: str | None = None
    gold_rate: float = 0.0
    instructions: str | None = None
    force: bool = False
    depth: int = 128
    fresh_wait_s: float = 0.5
    exit_when_done: bool = True


def is_loopback(host: str) -> bool:
    if host in ("localhost", "localhost.localdomain"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_options(opt: ServeOptions) -> None:
    if opt.port < 0 or opt.port > 65535:
        raise OprlError(f"--port must be 0-65535 (0 = any free port), got {opt.port}")
    if opt.per_pair < 1:
        raise OprlError(f"--per-pair must be at least 1, got {opt.per_pair}")
    check_n_and_size(opt.n, opt.size)
    if opt.fps <= 0:
        raise OprlError(f"--fps must be positive, got {opt.fps}")
    if not 0.0 <= opt.gold_rate < 1.0:
        raise OprlError(f"--gold-rate must be in [0, 1), got {opt.gold_rate}")
    if opt.gold_rate > 0 and not opt.gold:
        raise OprlError("--gold-rate needs --gold LABELS (a labels file with the answers)")
    seen = set()
    for a in opt.annotators:
        if not NAME_RE.match(a):
            raise OprlError(f"--annotators: '{a}' is not a plain name (1-40 letters, digits or "
                            "_.@+- characters)")
        if a in seen:
            raise OprlError(f"--annotators: '{a}' is named twice")
        seen.add(a)
    if opt.per_pair > 1 and opt.annotators and opt.per_pair > len(opt.annotators):
        raise OprlError(f"--per-pair {opt.per_pair} needs at least that many annotators; "
                        f"--annotators names {len(opt.annotators)}")


def sequential(opt: ServeOptions) -> bool:
    """One named annotator, one answer per pair, no gold: live active learning exactly as at
    the terminal (each pair chosen with every answer before it). Otherwise the crowd's
    background refit and ranking."""
    return bool(opt.active) and len(opt.annotators) == 1 and opt.per_pair == 1 and \
        not opt.gold


def output_path(opt: ServeOptions) -> Path:
    src = opt.active or opt.queries
    if opt.output:
        return Path(opt.output)
    if not src:
        raise OprlError("give QUERIES or --active POOL")
    return default_out(src, "live-labels" if opt.active else "labels")


def build_hub(opt: ServeOptions, out: Path, log):
    """(hub, dataset, title, dataset path, dataset sha256) for the options; the labels file at
    ``out`` is resumed."""
    gold = read_labels(opt.gold) if opt.gold else None
    if opt.active:
        return _live_hub(opt, out, gold, log)
    return _static_hub(opt, out, gold, log)


def _check_gold(opt: ServeOptions, gold, dataset_sha256: str) -> None:
    if gold is not None and gold.dataset_sha256 != dataset_sha256:
        raise OprlError(f"{opt.gold}: gold labels of another dataset ({gold.dataset})")


def _live_hub(opt: ServeOptions, out: Path, gold, log):
    pool, ds, ds_path = open_pool(opt.active)
    model, model_sha = open_model(opt.model, ds)
    check_epochs(opt.epochs)
    prov = Provenance.make([opt.active] + ([opt.model] if opt.model else []) +
                           ([opt.gold] if opt.gold else []), seed=opt.seed)
    store = LabelStore(out, pool.dataset, pool.dataset_sha256, pool.sha256 or None, prov,
                       replace=opt.force)
    if len(store.labels):
        check_labels_for_pool(pool, store.labels, str(store.path))
    _check_gold(opt, gold, pool.dataset_sha256)
    if sequential(opt):
        # one person: the terminal's own live core (LiveLearner + Speculator), so every
        # pair shown is the one a sequential refit-and-pick chooses
        iopt = types.SimpleNamespace(model=opt.model, epochs=opt.epochs, active=opt.active,
                                     acq=opt.acq, seed=opt.seed, n=opt.n, speculate=True)
        src = live_source(iopt, ds, pool, store, log)
        picker = SequentialPicker(src, store)
        first = src.first_row
        resumed = first < len(store.labels)
    else:
        learner = LiveLearner(ds, pool, opt.acq, model, opt.seed, opt.epochs,
                              dataset_ref=pool.dataset, dataset_sha256=pool.dataset_sha256)
        settings = session_settings(pool, opt.model, model_sha, opt.acq, opt.seed, opt.epochs)
        first, resumed = open_live_session(store, settings)
        picker = RankedPicker(learner, store.labels, opt.n, depth=opt.depth,
                              fresh_wait_s=opt.fresh_wait_s, log=log)
        picker.resume(store.labels, first)
    hub = Hub(store, picker, opt.per_pair, first, gold, opt.gold_rate, opt.seed)
    title = f"{dataset_name(ds)}: {opt.n} pairs chosen live"
    if resumed:
        log(f"resuming {out}: {len(store.labels) - first} answers of this session")
    return hub, ds, title, str(Path(ds_path).resolve()), pool.dataset_sha256


def _static_hub(opt: ServeOptions, out: Path, gold, log):
    q, ds, ds_path, pairs = open_queries(opt.queries)
    _check_gold(opt, gold, q.dataset_sha256)
    prov = Provenance.make([opt.queries] + ([opt.gold] if opt.gold else []), seed=opt.seed)
    store = LabelStore(out, q.dataset, q.dataset_sha256, q.pool_sha256 or None, prov,
                       replace=opt.force)
    hub = Hub(store, StaticPicker(pairs), opt.per_pair, 0, gold, opt.gold_rate, opt.seed)
    if len(store.labels):
        p = hub.progress()
        log(f"resuming {out}: {p['done']} of {p['total']} answers given already")
    return hub, ds, f"{dataset_name(ds)}: {len(q)} pairs", str(Path(ds_path).resolve()), \
        q.dataset_sha256


def serve(opt: ServeOptions, log=None) -> Path:
    """Serve the page until done or Ctrl-C; returns the labels path."""
    log = log or (lambda s: sys.stderr.write(s + "\n"))
    check_options(opt)
    try:  # the web extra is optional: say how to get it
        import starlette  # noqa: F401
        import uvicorn  # noqa: F401
    except ImportError:
        raise OprlError("--serve needs the web extra: pip install 'oprl[web]'") from None
    loop = is_loopback(opt.host)
    out = output_path(opt)
    instructions = ""
    if opt.instructions:
        try:
            text = Path(opt.instructions).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise OprlError(f"{opt.instructions}: cannot read the instructions ({e}); give a "
                            "Markdown text file") from None
        instructions = render_markdown(text)
    with labels_lock(out):
        hub, ds, title, ds_ref, ds_sha = build_hub(opt, out, log)
        if hub.done and opt.exit_when_done:
            hub.close()
            log(f"{out}: every pair is answered already; nothing to ask")
            return out
        try:
            return _run(opt, hub, ds, title, ds_ref, ds_sha, out, loop, instructions, log)
        finally:
            hub.close()


def _run(opt, hub, ds, title, ds_ref, ds_sha, out, loop, instructions, log) -> Path:
    import uvicorn  # optional (the web extra); serve checked it is there

    tokens = {secrets.token_urlsafe(18): a for a in opt.annotators}
    shared = None if (loop or tokens) else secrets.token_urlsafe(18)
    media = MediaCache(ds, opt.size)
    server_box: list = []
    done_at: list = []

    def on_done():
        if opt.exit_when_done and not done_at:
            done_at.append(time.monotonic())

            def stop():
                time.sleep(0.5)  # the last answer's response goes out first
                if server_box:
                    server_box[0].should_exit = True
            threading.Thread(target=stop, daemon=True).start()

    cfg = WebConfig(hub, media, title=title, tokens=tokens, shared_token=shared,
                    instructions_html=instructions, dataset=ds_ref, dataset_sha256=ds_sha,
                    labels_path=str(Path(out).resolve()), fps=opt.fps, on_done=on_done, log=log)
    app = build_app(cfg)
    fam = socket.AF_INET6 if ":" in opt.host else socket.AF_INET
    sock = socket.socket(fam, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((opt.host, opt.port))
    except OSError as e:
        sock.close()
        raise OprlError(f"cannot listen on {opt.host}:{opt.port} ({e.strerror}); pick another "
                        "--port (0 = any free one) or --host") from None
    sock.listen(256)
    port = sock.getsockname()[1]
    h = f"[{opt.host}]" if fam == socket.AF_INET6 else opt.host
    base = f"http://{h}:{port}/"
    try:
        media.prefetch([u.pair for u in hub.upcoming(2)])
    except Exception:  # noqa: BLE001 - best effort
        pass
    if shared:
        log(f"url: {base}?token={shared}")
    else:
        log(f"url: {base}")
    for tok, a in tokens.items():
        log(f"  {a}: {base}?token={tok}")
    if not loop:
        log(f"listening on {opt.host} (not loopback): every request needs its token")
    config = uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off",
                            timeout_keep_alive=30, limit_concurrency=512,
                            timeout_graceful_shutdown=5)
    server = uvicorn.Server(config)
    server_box.append(server)
    interrupted = False
    try:
        server.run(sockets=[sock])
    except KeyboardInterrupt:
        interrupted = True
    finally:
        media.close()
        sock.close()
        stats = {"answers": hub.answers_now, "requests": cfg.requests, "errors": cfg.errors}
        timing = ""
        if cfg.latencies and cfg.state_s:
            timing = (f"; server p95: saving an answer {np.percentile(cfg.latencies, 95):.3f} s,"
                      f" the next pair {np.percentile(cfg.state_s, 95):.3f} s")
        ps = getattr(hub.picker, "cycle_s", None)
        if ps:
            timing += f"; {len(ps)} refit+rank cycles, median {np.median(ps):.2f} s"
        log(f"{'interrupted' if interrupted else 'stopped'}: {hub.answers_now} answers this run, "
            f"{len(hub.store.labels)} labels in {out} ({stats['requests']} requests{timing})")
    return out
