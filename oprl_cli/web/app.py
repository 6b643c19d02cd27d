"""The labelling page's HTTP API: a Starlette app over a :class:`~oprl_cli.interactive.hub.Hub`.

Routes (every response is JSON except the page, its assets and the media):

* ``GET /`` the page; ``GET /static/{app.js,app.css}`` its assets (package data, no CDN);
* ``GET /api/state`` the caller's current pair, progress and status;
* ``POST /api/answer`` ``{"pair": "p12", "label": "A"|"B"|"equal"|"skip", "watch_s": 3.2}``:
  saved to disk (atomic rewrite + fsync) before the 200 is sent;
* ``POST /api/undo``: removes the caller's last answer and asks that pair again;
* ``POST /api/leave``: gives the caller's current pair back (others may answer it);
* ``GET /media/{pair}/{a.jpg,b.jpg,summary.png}``: a pair's frame strips and summary, rendered
  in memory; nothing a client names is ever looked up on the filesystem;
* ``GET /api/health``.

Who calls: with ``tokens`` (``--annotators alice,bob``) the token (header ``X-Oprl-Token`` or
query ``token``) names the annotator and is required on every request, compared in constant
time; off loopback without ``--annotators`` one session token is required and the name comes
from ``annotator``; on loopback without tokens, ``annotator`` (query or body) names the caller.
A missing or wrong token is a 403. Bodies over ``MAX_BODY`` bytes are a 413, malformed JSON a
400, an unknown pair a 404, a pair answered already (or not the caller's) a 409: always with a
JSON ``{"error": ...}``. Every handler catches everything, so no request stops the server.
"""

from __future__ import annotations

import hmac
import html as _html
import json
import math
import re
import threading
import time
from importlib import resources
from urllib.parse import urlencode

from markdown_it import MarkdownIt

from oprl_cli.formats.labels import LABEL_A, LABEL_B, LABEL_EQUAL, LABEL_SKIP
from oprl_cli.interactive.hub import HubError
from oprl_cli.web.media import strip_cols

MAX_BODY = 16 * 1024
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.@+-]{0,39}$")
LABELS_IN = {"A": LABEL_A, "B": LABEL_B, "equal": LABEL_EQUAL, "skip": LABEL_SKIP}
ASSETS = {"app.js": "text/javascript; charset=utf-8", "app.css": "text/css; charset=utf-8"}
MEDIA = {"a.jpg": "image/jpeg", "b.jpg": "image/jpeg", "summary.png": "image/png"}


class ApiError(Exception):
    def __init__(self, status: int, msg: str):
        super().__init__(msg)
        self.status, self.msg = status, msg


def asset(name: str) -> bytes:
    return resources.files("oprl_cli.web").joinpath("static", name).read_bytes()


def render_markdown(text: str) -> str:
    """Markdown to HTML with raw HTML escaped and unsafe links (javascript:, data:) refused."""
    return MarkdownIt("commonmark", {"html": False}).render(text)


class WebConfig:
    def __init__(self, hub, media, *, title: str = "oprl label", tokens: dict | None = None,
                 shared_token: str | None = None, instructions_html: str = "",
                 dataset: str = "", dataset_sha256: str = "", labels_path: str = "",
                 fps: float = 12.0, on_done=None, log=None):
        self.hub, self.media = hub, media
        self.title = title
        self.tokens = dict(tokens or {})  # token -> annotator
        self.shared_token = shared_token
        self.instructions_html = instructions_html
        self.dataset, self.dataset_sha256 = dataset, dataset_sha256
        self.labels_path = labels_path
        self.fps = float(fps)
        self.on_done = on_done or (lambda: None)
        self.log = log or (lambda s: None)
        self.latencies: list[float] = []  # server side: answer received -> saved
        self.state_s: list[float] = []  # server side: state request -> its answer
        self.requests = 0
        self.errors = 0
        self._lock = threading.Lock()


def _token_of(request) -> str | None:
    t = request.headers.get("x-oprl-token")
    if t is None:
        t = request.query_params.get("token")
    return t


def _match(token: str | None, secret: str) -> bool:
    return token is not None and hmac.compare_digest(token.encode(), secret.encode())


def who(cfg: WebConfig, request, body: dict | None = None, need_name: bool = True) -> str | None:
    """The caller's annotator name, or ApiError 403/400."""
    tok = _token_of(request)
    if cfg.tokens:
        name = None
        for secret, n in cfg.tokens.items():  # every token compared: no early exit
            if _match(tok, secret):
                name = n
        if name is None:
            raise ApiError(403, "missing or wrong token; open the link oprl printed for you")
        return name
    if cfg.shared_token is not None and not _match(tok, cfg.shared_token):
        raise ApiError(403, "missing or wrong token; open the link oprl printed")
    name = request.query_params.get("annotator")
    if name is None and body is not None:
        name = body.get("annotator")
    if name is None:
        if not need_name:
            return None
        raise ApiError(400, "say who you are: add ?annotator=NAME to the address")
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise ApiError(400, "an annotator name is 1-40 letters, digits or _.@+- characters")
    return name


async def read_json(request) -> dict:
    n = request.headers.get("content-length")
    if n is not None:
        try:
            if int(n) > MAX_BODY:
                raise ApiError(413, f"request body over {MAX_BODY} bytes")
        except ValueError:
            raise ApiError(400, "bad Content-Length") from None
    chunks, size = [], 0
    async for c in request.stream():
        size += len(c)
        if size > MAX_BODY:
            raise ApiError(413, f"request body over {MAX_BODY} bytes")
        chunks.append(c)
    raw = b"".join(chunks)
    if not raw:
        return {}
    try:
        obj = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):  # (deep nesting: RecursionError)
        raise ApiError(400, "the body is not valid JSON") from None
    if not isinstance(obj, dict):
        raise ApiError(400, "the body must be a JSON object")
    return obj


def pair_json(cfg: WebConfig, it, q: str) -> dict:
    p = it.pair
    return {"id": it.id, "start_a": p.start_a, "start_b": p.start_b, "length": p.length,
            "gold": it.gold != -2, "fps": cfg.fps,
            "media": {k.split(".")[0]: f"media/{it.id}/{k}{q}" for k in MEDIA}}


def state(cfg: WebConfig, name: str, q: str, wait: bool = True) -> dict:
    hub = cfg.hub
    it = hub.current(name, wait=wait)
    meta = None
    if it is not None:
        # the strip's layout is known without rendering it: the page reads the frame size
        # from the image, so this answer never waits for the renderer (the media requests do)
        meta = {"frames": int(it.pair.length), "cols": strip_cols(int(it.pair.length))}
        try:
            cfg.media.prefetch([it.pair] + [u.pair for u in hub.upcoming(2)])
        except Exception:  # noqa: BLE001 - best effort
            pass
    done = hub.done
    out = {"annotator": name, "pair": None if it is None else dict(pair_json(cfg, it, q),
                                                                    strip=meta),
           "progress": hub.progress(name), "status": dict(hub.picker.status(), done=done,
                                                          waiting=it is None and not done),
           "dataset": cfg.dataset, "dataset_sha256": cfg.dataset_sha256,
           "labels": cfg.labels_path, "title": cfg.title}
    if done:
        cfg.on_done()
    return out


def qs(request) -> str:
    """What every link of this caller carries (their token or name)."""
    keep = {k: request.query_params[k] for k in ("token", "annotator")
            if k in request.query_params}
    return ("?" + urlencode(keep)) if keep else ""


def index_html(query: str) -> str:
    """The page, its stylesheet and script links carrying the caller's ``query``."""
    q = _html.escape(query)
    html = asset("index.html").decode()
    return html.replace('"static/app.css"', f'"static/app.css{q}"').replace(
        '"static/app.js"', f'"static/app.js{q}"')


def answer_fields(body: dict) -> tuple[str, int, float | None, str | None]:
    """``(pair id, label, watch_s, teacher)`` of a POSTed answer; bad fields raise ApiError 400."""
    pair = body.get("pair")
    label = body.get("label")
    if not isinstance(pair, str) or not pair or len(pair) > 40:
        raise ApiError(400, "'pair' must be the id of the pair shown, e.g. \"p12\"")
    if label not in LABELS_IN:
        raise ApiError(400, "'label' must be one of A, B, equal, skip")
    watch = body.get("watch_s")
    if watch is not None:
        if isinstance(watch, bool) or not isinstance(watch, (int, float)) or \
                not math.isfinite(watch) or not 0 <= watch <= 86400:
            raise ApiError(400, "'watch_s' must be seconds between 0 and 86400")
        watch = float(watch)
    teacher = body.get("teacher")
    if teacher is not None:
        if not isinstance(teacher, str) or not teacher.startswith("oracle:") or \
                len(teacher) > 300:
            raise ApiError(400, "'teacher' is only for simulated annotators: "
                           "\"oracle:...\", at most 300 characters")
    return pair, LABELS_IN[label], watch, teacher


def _error_replies(cfg: WebConfig, JSONResponse):
    """``(err, guarded)``: a counted JSON error reply, and the wrapper that counts each request
    and turns what an endpoint raises into one (nothing a client sends stops the server)."""
    def err(status: int, msg: str):
        with cfg._lock:
            cfg.errors += 1
        return JSONResponse({"error": msg}, status_code=status,
                            headers={"Cache-Control": "no-store"})

    def guarded(fn):
        async def handler(request):
            with cfg._lock:
                cfg.requests += 1
            try:
                return await fn(request)
            except ApiError as e:
                return err(e.status, e.msg)
            except Exception as e:  # noqa: BLE001 - nothing a client sends stops the server
                if isinstance(e, HubError):
                    return err(e.status, str(e))
                cfg.log(f"internal error on {request.url.path}: {e!r}")
                return err(500, "internal error; the server goes on (see its log)")
        return handler
    return err, guarded


def build_app(cfg: WebConfig):
    # starlette is optional (the web extra): serve() checks for it before this runs
    from starlette.applications import Starlette
    from starlette.concurrency import run_in_threadpool
    from starlette.exceptions import HTTPException
    from starlette.responses import JSONResponse, Response
    from starlette.routing import Route

    err, guarded = _error_replies(cfg, JSONResponse)

    async def index(request):
        who(cfg, request, need_name=False)
        return Response(index_html(qs(request)), media_type="text/html; charset=utf-8",
                        headers={"Cache-Control": "no-store",
                                 "Content-Security-Policy": "default-src 'self'; img-src 'self' "
                                 "data: blob:; style-src 'self'; script-src 'self'"})

    async def static(request):
        who(cfg, request, need_name=False)
        name = request.path_params["name"]
        if name not in ASSETS:
            raise ApiError(404, "no such file")
        return Response(asset(name), media_type=ASSETS[name])

    async def api_state(request):
        name = who(cfg, request)
        wait = request.query_params.get("wait", "1") != "0"
        t0 = time.perf_counter()
        out = await run_in_threadpool(state, cfg, name, qs(request), wait)
        with cfg._lock:
            cfg.state_s.append(time.perf_counter() - t0)
        out["instructions_html"] = cfg.instructions_html
        return JSONResponse(out, headers={"Cache-Control": "no-store"})

    async def api_answer(request):
        if request.method != "POST":
            raise ApiError(405, "POST an answer")
        body = await read_json(request)
        name = who(cfg, request, body)
        pair, label, watch, teacher = answer_fields(body)
        t0 = time.perf_counter()
        saved = await run_in_threadpool(cfg.hub.answer, name, pair, label, watch, teacher)
        with cfg._lock:
            cfg.latencies.append(time.perf_counter() - t0)
        if await run_in_threadpool(lambda: cfg.hub.done):
            cfg.on_done()  # the last answer: the server ends after this response
        # the answer is on disk (atomic rewrite + fsync) before this response is sent
        return JSONResponse({"saved": saved}, headers={"Cache-Control": "no-store"})

    def caller_action(verb: str, act, reply):
        """A POST that names its caller and does one thing for them in the hub."""
        async def endpoint(request):
            if request.method != "POST":
                raise ApiError(405, f"POST to {verb}")
            body = await read_json(request)
            name = who(cfg, request, body)
            done = await run_in_threadpool(act, name)
            return JSONResponse(reply(name, done), headers={"Cache-Control": "no-store"})
        return endpoint

    api_undo = caller_action("undo", lambda name: cfg.hub.undo(name),
                             lambda name, undone: {"undone": undone})
    api_leave = caller_action("leave", lambda name: cfg.hub.release(name),
                              lambda name, _: {"left": name})

    async def media(request):
        who(cfg, request, need_name=False)
        pid, part = request.path_params["pair"], request.path_params["part"]
        if part not in MEDIA:
            raise ApiError(404, "no such media")
        it = cfg.hub.item(pid)
        if it is None:
            raise ApiError(404, f"unknown pair '{pid}'")
        m = await run_in_threadpool(cfg.media.get, it.pair)
        data = {"a.jpg": m.a, "b.jpg": m.b, "summary.png": m.summary}[part]
        return Response(data, media_type=MEDIA[part],
                        headers={"Cache-Control": "private, max-age=3600"})

    async def health(request):
        who(cfg, request, need_name=False)
        return JSONResponse({"ok": True, "labels": len(cfg.hub.store.labels)})

    async def not_found(request, exc):
        return err(getattr(exc, "status_code", 404), str(getattr(exc, "detail", "not found")))

    routes = [
        Route("/", guarded(index)),
        Route("/static/{name}", guarded(static)),
        Route("/api/state", guarded(api_state)),
        Route("/api/answer", guarded(api_answer), methods=["POST", "GET", "PUT", "DELETE"]),
        Route("/api/undo", guarded(api_undo), methods=["POST", "GET", "PUT", "DELETE"]),
        Route("/api/leave", guarded(api_leave), methods=["POST", "GET", "PUT", "DELETE"]),
        Route("/api/health", guarded(health)),
        Route("/media/{pair}/{part}", guarded(media)),
    ]
    return Starlette(routes=routes, exception_handlers={HTTPException: not_found})
