"""Crowd load: many simulated annotators against one `oprl label --serve --active` server.

20 annotators (``--annotators``) each give 15 answers (``--answers``), thinking 3 s per pair
(``--think-s``), through the page's HTTP API: the code of ``oprl label --oracle --remote``
(:func:`oprl_cli.web.remote.run_remote`), one thread each in this process, sharing one loaded
copy of the dataset. The server is the real command in a subprocess, on a pool of the
maze2d-umaze 1M-step dataset (``--dataset``; make it with ``oprl collect maze2d-umaze -o DIR``,
~80 s), live active learning with ``--acq`` from a reward model fitted on 5 random oracle
answers (7 members, 5 epochs), refitted on everyone's answers in the background.

Checks: the labels file holds exactly the acknowledged answers, each once, under the right
annotator with the right label. Reports: the p50/p95/max time from sending an answer to having
the next pair (the latency a person waits; goal p95 <= 1 s with look-ahead), the server's RSS
at start (when it printed its url), its peak and at the end, the refit cycles, and the load
average. Writes the JSON to ``--json`` (default results/crowd-load.json).

    python benchmarks/bench_crowd_load.py --dataset /tmp/umaze1m
    python benchmarks/bench_crowd_load.py --dataset D --annotators 5 --answers 4 --think-s 0.5
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def oprl(*args) -> str:
    r = subprocess.run([sys.executable, "-m", "oprl_cli", *map(str, args)], capture_output=True,
                       text=True)
    if r.returncode != 0:
        sys.exit(f"oprl {' '.join(map(str, args))} failed:\n{r.stderr}")
    return r.stdout.strip()


def rss_mb(pid: int) -> float | None:
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--annotators", type=int, default=20)
    ap.add_argument("--answers", type=int, default=15)
    ap.add_argument("--think-s", type=float, default=3.0)
    ap.add_argument("--acq", default="ensem-dis")
    ap.add_argument("--snippets", type=int, default=1000)
    ap.add_argument("--pairs", type=int, default=10000)
    ap.add_argument("--work", default=None)
    ap.add_argument("--json", default=str(ROOT / "results" / "crowd-load.json"))
    a = ap.parse_args()

    work = Path(a.work or tempfile.mkdtemp(prefix="oprl-crowd-"))
    work.mkdir(parents=True, exist_ok=True)
    t_setup = time.perf_counter()
    pool = oprl("pool", a.dataset, "--snippets", a.snippets, "--pairs", a.pairs, "--seed", "0",
                "-o", work / "pool.h5", "--force")
    q0 = oprl("query", pool, "--acq", "random", "-n", "5", "--seed", "0", "-o", work / "q0.h5",
              "--force")
    lab0 = oprl("label", "--oracle", q0, "-o", work / "lab0.h5", "--force")
    model = oprl("fit-reward", lab0, "--seed", "0", "-o", work / "reward0.h5", "--force")
    setup_s = time.perf_counter() - t_setup

    n_total = a.annotators * a.answers
    out = work / "crowd.h5"
    for p in (out, Path(str(out) + ".live.json")):
        p.unlink(missing_ok=True)
    load0 = os.getloadavg()
    err_path = work / "server.err"
    err_f = open(err_path, "w")
    srv = subprocess.Popen([sys.executable, "-m", "oprl_cli", "label", "--serve", "--active", pool,
                            "--model", model, "--acq", a.acq, "-n", str(n_total), "-o", str(out),
                            "--port", "0"], stdout=subprocess.PIPE, stderr=err_f, text=True)
    url = None
    t0 = time.monotonic()
    while url is None and srv.poll() is None and time.monotonic() - t0 < 300:
        m = re.search(r"^url: (http://\S+)", err_path.read_text(), re.M)
        url = m.group(1) if m else None
        time.sleep(0.05)
    if url is None:
        sys.exit("the server printed no url:\n" + err_path.read_text())
    rss = [(0.0, rss_mb(srv.pid))]
    stop = threading.Event()

    def sample():
        t = time.monotonic()
        while not stop.is_set():
            r = rss_mb(srv.pid)
            if r is not None:
                rss.append((time.monotonic() - t, r))
            stop.wait(0.5)
    threading.Thread(target=sample, daemon=True).start()

    from oprl_cli.api import teacher
    from oprl_cli.reward.pool import load_dataset_checked
    from oprl_cli.formats.pool import read_pool
    from oprl_cli.web.remote import run_remote

    pl = read_pool(pool)
    ds, _ = load_dataset_checked(pl.dataset, pl.dataset_sha256, near=pool)
    results: dict = {}
    errors: list = []

    def annotator(i: int):
        name = f"ann-{i:02d}"
        try:
            results[name] = run_remote(url, name, teacher("gt", mistake=0.1 * (i % 5)), seed=i,
                                       think_s=a.think_s, max_answers=a.answers, dataset=ds)
        except Exception as e:  # noqa: BLE001 - reported below
            errors.append(f"{name}: {e!r}")
    t_run = time.perf_counter()
    threads = [threading.Thread(target=annotator, args=(i,)) for i in range(a.annotators)]
    for t in threads:
        t.start()
        time.sleep(0.05)  # people do not all arrive in the same millisecond
    for t in threads:
        t.join()
    run_s = time.perf_counter() - t_run
    load1 = os.getloadavg()
    try:
        stdout, _ = srv.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        srv.terminate()
        stdout, _ = srv.communicate(timeout=60)
    stop.set()
    err_f.close()
    err_lines = err_path.read_text().splitlines(keepends=True)

    from oprl_cli.formats.labels import read_labels

    lab = read_labels(out)
    acked = [(name, pid, label) for name, r in results.items() for pid, label in r.acknowledged]
    names = {0: "A", 1: "B", 2: "equal", -1: "skip"}
    rows = [(lab.annotator[i], f"p{int(lab.pair_index[i])}", names[int(lab.label[i])])
            for i in range(len(lab))]
    lat = [x for r in results.values() for x in r.latencies]
    checks = {
        "acknowledged": len(acked),
        "rows": len(lab),
        "rows_equal_acknowledged": sorted(rows) == sorted(acked),
        "each_pair_once": len({r[1] for r in rows}) == len(rows),
        "server_exit": srv.returncode,
        "server_stdout": stdout.strip(),
        "errors": errors,
    }
    rep = {
        "dataset": a.dataset, "annotators": a.annotators, "answers_each": a.answers,
        "think_s": a.think_s, "acq": a.acq, "pool": {"snippets": a.snippets, "pairs": a.pairs},
        "setup_s": round(setup_s, 1), "run_s": round(run_s, 1),
        "latency_s": {"n": len(lat), "p50": round(float(np.percentile(lat, 50)), 4),
                      "p95": round(float(np.percentile(lat, 95)), 4),
                      "max": round(float(np.max(lat)), 4)} if lat else None,
        "server_rss_mb": {"start": round(rss[0][1] or 0, 1),
                          "peak": round(max(r for _, r in rss if r), 1),
                          "end": round(rss[-1][1] or 0, 1)},
        "loadavg_before": load0, "loadavg_after_run": load1,
        "server_log_tail": "".join(err_lines[-3:]),
        "checks": checks,
        "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(rep, indent=1) + "\n")
    print(json.dumps(rep, indent=1))
    ok = checks["rows_equal_acknowledged"] and checks["each_pair_once"] and \
        checks["acknowledged"] == len(lab) == n_total and not errors
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
