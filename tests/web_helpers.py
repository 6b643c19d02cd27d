"""Helpers for the `oprl label --serve` tests: a tiny maze dataset, a server in a subprocess,
and plain HTTP requests (stdlib only)."""

from __future__ import annotations

import http.client
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from urllib.parse import urlsplit

PY = sys.executable


def make_setup(d: Path, length: int = 20) -> dict:
    """maze2d-umaze 3,000 steps, a pool of ``length``-step snippets, 4 random queries (q) and
    3 labelled ones (lab0); the web tests' and the terminal prompt's tests' data."""
    from conftest import run_cli

    ds = d / "umaze.h5"
    assert run_cli("collect", "maze2d-umaze", "--steps", "3000", "-o", ds).code == 0
    pool = d / "pool.h5"
    r = run_cli("pool", ds, "-o", pool, "--snippets", "24", "--pairs", "80", "--heldout", "5",
                "--length", str(length))
    assert r.code == 0, r.err
    q = d / "q.h5"
    assert run_cli("query", pool, "--acq", "random", "-n", "4", "-o", q, "--seed", "1").code == 0
    q0 = d / "q0.h5"
    assert run_cli("query", pool, "--acq", "random", "-n", "3", "-o", q0, "--seed", "2").code == 0
    lab0 = d / "lab0.h5"
    assert run_cli("label", "--oracle", q0, "-o", lab0).code == 0
    return {"dir": d, "ds": ds, "pool": pool, "q": q, "q0": q0, "lab0": lab0}


class Server:
    """``oprl label ... --serve`` in a subprocess; ``url`` once it listens."""

    def __init__(self, *args, cwd=None, timeout: float = 90.0, env=None):
        e = dict(os.environ, PYTHONUNBUFFERED="1", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
        e.update(env or {})
        self.proc = subprocess.Popen([PY, "-m", "oprl_cli", "label", *map(str, args), "--serve"],
                                     cwd=cwd, env=e, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self.err_lines: list[str] = []
        self.url = None
        self.links: dict[str, str] = {}
        self._t = threading.Thread(target=self._drain, daemon=True)
        self._t.start()
        t0 = time.monotonic()
        while self.url is None and time.monotonic() - t0 < timeout:
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)

    def _drain(self):
        for line in self.proc.stderr:
            self.err_lines.append(line)
            m = re.match(r"url: (http://\S+)", line)
            if m:
                self.url = m.group(1)
            m = re.match(r"\s+([A-Za-z0-9_.@+-]+): (http://\S+)", line)
            if m:
                self.links[m.group(1)] = m.group(2)

    def link(self, name: str, timeout: float = 15.0) -> str:
        """The annotator's link: the server prints them on stderr after the ``url:`` line, so
        wait for the reader thread to get there."""
        t0 = time.monotonic()
        while name not in self.links and time.monotonic() - t0 < timeout:
            if self.proc.poll() is not None and not self._t.is_alive():
                break
            time.sleep(0.02)
        assert name in self.links, f"no link for {name!r} on stderr: {self.err}"
        return self.links[name]

    @property
    def err(self) -> str:
        return "".join(self.err_lines)

    def stop(self, sig=signal.SIGINT, timeout: float = 60.0) -> tuple[int, str]:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        out, _ = self.proc.communicate(timeout=timeout)
        self._t.join(5)
        return self.proc.returncode, out

    def wait(self, timeout: float = 60.0) -> tuple[int, str]:
        out, _ = self.proc.communicate(timeout=timeout)
        self._t.join(5)
        return self.proc.returncode, out

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


def request(url: str, method: str = "GET", body=None, headers=None, raw: bytes | None = None,
            timeout: float = 60.0) -> tuple[int, dict | bytes]:
    u = urlsplit(url)
    c = http.client.HTTPConnection(u.hostname, u.port, timeout=timeout)
    path = u.path + ("?" + u.query if u.query else "")
    data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
    h = {"Content-Type": "application/json"}
    h.update(headers or {})
    try:
        c.request(method, path, body=data, headers=h)
        r = c.getresponse()
        payload = r.read()
    finally:
        c.close()
    ctype = r.getheader("Content-Type", "")
    if "json" in ctype and payload:
        return r.status, json.loads(payload.decode())
    return r.status, payload


def api(server_url: str, path: str, annotator: str | None = None, token: str | None = None,
        **kw):
    q = []
    if annotator:
        q.append(f"annotator={annotator}")
    if token:
        q.append(f"token={token}")
    return request(server_url + path + ("?" + "&".join(q) if q else ""), **kw)
