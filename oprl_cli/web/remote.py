"""`oprl label --oracle --remote URL --annotator NAME`: a simulated annotator that answers
through the page's own HTTP endpoints, as a browser does (GET /api/state, think, POST
/api/answer), with B-Pref's teacher knobs. The crowd demo, the load test and a way to study
noisy crowds offline.

It loads the dataset the server names (SHA-256 checked) to judge pairs with its teacher, and
records per answer the seconds from sending the answer to having the next pair (the latency a
person would wait) in ``--latency-log``.
"""

from __future__ import annotations

import http.client
import json
import time
from dataclasses import dataclass, field
from urllib.parse import urlencode, urlsplit, parse_qsl

import numpy as np

from oprl_cli.errors import OprlError
from oprl_cli.reward.pool import load_dataset_checked
from oprl_cli.reward.teachers import teach

LABEL_OUT = {0: "A", 1: "B", 2: "equal", -1: "skip"}


@dataclass
class RemoteResult:
    answers: int = 0
    labels_path: str = ""
    latencies: list = field(default_factory=list)  # answer sent -> next pair (or end) known
    conflicts: int = 0
    acknowledged: list = field(default_factory=list)  # (pair id, label) the server saved
    status: str = "done"


class Client:
    def __init__(self, url: str, annotator: str | None, timeout: float = 120.0):
        u = urlsplit(url)
        if u.scheme != "http" or not u.hostname:
            raise OprlError(f"--remote: '{url}' is not an http:// address; give the url the "
                            "server printed")
        self.host, self.port = u.hostname, u.port or 80
        self.base = u.path.rstrip("/") + "/"
        q = dict(parse_qsl(u.query))
        self.token = q.get("token")
        self.params = {}
        if self.token:
            self.params["token"] = self.token
        if annotator:
            self.params["annotator"] = annotator
        self.timeout = timeout
        self.conn = None

    def _conn(self):
        if self.conn is None:
            self.conn = http.client.HTTPConnection(self.host, self.port, timeout=self.timeout)
        return self.conn

    def request(self, method: str, path: str, body: dict | None = None) -> tuple[int, dict]:
        url = self.base + path + ("?" + urlencode(self.params) if self.params else "")
        data = None if body is None else json.dumps(body).encode()
        headers = {"Content-Type": "application/json"}
        if self.token:
            headers["X-Oprl-Token"] = self.token
        for attempt in range(2):
            try:
                c = self._conn()
                c.request(method, url, body=data, headers=headers)
                r = c.getresponse()
                raw = r.read()
                try:
                    obj = json.loads(raw.decode() or "{}")
                except ValueError:
                    obj = {"error": raw[:200].decode(errors="replace")}
                return r.status, obj
            except (http.client.HTTPException, OSError):
                if self.conn is not None:
                    self.conn.close()
                self.conn = None
                if attempt == 1 or method == "POST":
                    raise
        raise AssertionError("unreachable")


def _leave(c: Client) -> None:
    try:
        c.request("POST", "api/leave", {})
    except OSError:
        pass


def run_remote(url: str, annotator: str | None, teacher, seed: int = 0, think_s: float = 0.0,
               max_answers: int | None = None, log=None, poll_s: float = 0.25,
               dataset=None) -> RemoteResult:
    """Answer until the server is done (or ``max_answers``); ``dataset``: the server's Dataset
    when the caller has it loaded (many simulated annotators in one process share it)."""
    log = log or (lambda s: None)
    cfg = teacher.validate()
    desc = cfg.describe()
    c = Client(url, annotator)
    res = RemoteResult()
    try:
        code, st = c.request("GET", "api/state")
    except OSError as e:
        raise OprlError(f"--remote {url}: cannot reach the server ({e}); is "
                        "`oprl label --serve` running there?") from None
    if code != 200:
        raise OprlError(f"--remote {url}: the server answered {code}: {st.get('error')}")
    res.labels_path = st.get("labels", "")
    ds = dataset if dataset is not None else \
        load_dataset_checked(st["dataset"], st["dataset_sha256"])[0]
    name = st.get("annotator", annotator)
    k = 0
    t_sent = None
    while True:
        if st["status"].get("done"):
            if t_sent is not None:
                res.latencies.append(time.perf_counter() - t_sent)
            break
        pair = st.get("pair")
        if pair is None:
            time.sleep(poll_s)
            try:
                code, st = c.request("GET", "api/state")
            except OSError:
                res.status = "server gone"
                break
            continue
        if t_sent is not None:
            res.latencies.append(time.perf_counter() - t_sent)
            t_sent = None
        if max_answers is not None and res.answers >= max_answers:
            _leave(c)
            break
        s = int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, k, pair["start_a"],
                                        pair["start_b"]]).generate_state(1)[0])
        label = int(teach(ds, cfg, [pair["start_a"]], [pair["start_b"]], pair["length"],
                          seed=s)[0])
        k += 1
        if think_s > 0:
            time.sleep(think_s)
        t_sent = time.perf_counter()
        try:
            code, ack = c.request("POST", "api/answer", {
                "pair": pair["id"], "label": LABEL_OUT[label], "watch_s": float(think_s),
                "teacher": desc})
        except OSError:
            res.status = "server gone"
            break
        if code == 200:
            res.answers += 1
            res.acknowledged.append((pair["id"], LABEL_OUT[label]))
            if max_answers is not None and res.answers >= max_answers:
                try:  # the wait a person would have for the next pair, then leave
                    c.request("GET", "api/state")
                    res.latencies.append(time.perf_counter() - t_sent)
                except OSError:
                    pass
                _leave(c)  # give back the pair the state handed out: others answer it
                break
        elif code == 409:
            res.conflicts += 1
            t_sent = None
        else:
            raise OprlError(f"--remote {url}: the server refused an answer ({code}: "
                            f"{ack.get('error')})")
        try:
            code, st = c.request("GET", "api/state")
        except OSError:
            res.status = "server gone"  # it ends when every pair is answered
            break
        if code != 200:
            raise OprlError(f"--remote {url}: the server answered {code}: {st.get('error')}")
    log(f"{name}: {res.answers} answers ({desc}){'; ' + res.status if res.status != 'done' else ''}")
    return res
