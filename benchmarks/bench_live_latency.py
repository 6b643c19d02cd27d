"""Live active learning latency: answer -> next active query on screen.

Runs ``oprl label --interactive --active POOL --model reward.h5 --acq ensem-dis`` in-process
(the same code path as the command: ``oprl_cli.interactive.run_interactive``) on a
pseudo-terminal speaking the kitty image protocol, with a simulated teacher that "watches" each
pair for ``--think-s`` seconds (a person's time) before answering. Reports p50/p95 of the time
from the answer to the next pair's image written to the terminal, over ``--answers`` answers,
and (``--baseline``) the same without speculation, and (``--verify``) checks that every pair
shown equals a sequential recomputation (refit + pick with the same labels and seeds).

Setup: maze2d-umaze 1M (``--dataset``, default /work/data/maze2d-umaze; make it with
``oprl collect maze2d-umaze -o /work/data/maze2d-umaze``), a pool of ``--snippets`` snippets
and ``--pairs`` candidate pairs (defaults: oprl pool's 1,000 and 10,000), 5 random initial pairs
answered by the rational oracle, a 7-member ensemble fitted on them (5 epochs), then live
refits of 1 epoch per answer.

    python benchmarks/bench_live_latency.py                      # defaults
    python benchmarks/bench_live_latency.py --snippets 250 --pairs 5000
    python benchmarks/bench_live_latency.py --answers 15 --baseline --precision bfloat16

``--precision`` is the scoring precision (``oprl label --precision``); refits stay float32.
``--busy`` keeps one other process spinning on a core for the whole run (the "other core
busy" condition of the live-loop goal). ``--device`` (default cpu; cuda or cuda:N) is where the
refits and the picks run (``oprl label --device``), the verification's too.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from oprl_cli import runtime  # noqa: E402

runtime.configure()  # the process settings `oprl` chooses, before torch is imported


def drain(fd: int, stop: threading.Event, counter: list) -> None:
    import select

    while not stop.is_set():
        r, _, _ = select.select([fd], [], [], 0.1)
        if r:
            try:
                counter[0] += len(os.read(fd, 1 << 16))
            except OSError:
                return


def setup(args, work: Path):
    from oprl_cli.formats.common import Provenance
    from oprl_cli.formats.dataset import dataset_sha256, read_dataset
    from oprl_cli.formats.labels import Labels, write_labels
    from oprl_cli.formats.pool import read_pool, write_pool
    from oprl_cli.reward.fit import fit_reward
    from oprl_cli.reward.model import RewardConfig, save_reward_model
    from oprl_cli.reward.pool import PoolSpec, pool_for_dataset
    from oprl_cli.reward.select import select_queries
    from oprl_cli.reward.teachers import TeacherConfig, teach

    t0 = time.perf_counter()
    ds = read_dataset(args.dataset)
    sha = dataset_sha256(args.dataset)
    print(f"dataset {args.dataset}: {len(ds):,} steps, read in {time.perf_counter() - t0:.1f} s")
    spec = PoolSpec(length=50, snippets=args.snippets, pairs=args.pairs, heldout=200,
                    seed=args.seed).validate()
    pool = pool_for_dataset(ds, spec, str(args.dataset), sha)
    write_pool(pool, work / "pool.h5", Provenance.make([args.dataset], seed=args.seed))
    pool = read_pool(work / "pool.h5")
    print(f"pool: {pool.num_snippets} snippets of 50 steps, {pool.num_pairs:,} candidate pairs")
    idx, _ = select_queries(None, ds, pool, "random", args.initial, seed=args.seed)
    sa, sb, ln = pool.pair_rows(idx)
    teacher = TeacherConfig()
    lab = teach(ds, teacher, sa, sb, ln, seed=args.seed)
    labels = Labels(str(args.dataset), sha, pool.sha256, sa, sb, ln, idx, lab,
                    [teacher.describe()] * len(idx), np.full(len(idx), time.time()))
    write_labels(labels, work / "initial.h5", Provenance.make([work / "pool.h5"]))
    t0 = time.perf_counter()
    cfg = RewardConfig(members=args.members, epochs=5)
    model, m = fit_reward(ds, labels, cfg, seed=args.seed)
    save_reward_model(model, work / "reward.h5", Provenance.make([work / "initial.h5"]), m)
    print(f"initial model: {args.members} members fitted on {len(idx)} pairs in "
          f"{time.perf_counter() - t0:.1f} s")
    return ds, pool, labels


def run(args, work: Path, tag: str, speculate: bool):
    import shutil

    from oprl_cli.interactive import InteractiveOptions, run_interactive
    from oprl_cli.reward.teachers import TeacherConfig

    out = work / f"live-{tag}.h5"
    for p in (out, out.with_name(out.name + ".live.json")):
        p.unlink(missing_ok=True)
    shutil.copy(work / "initial.h5", out)
    master, slave = os.openpty()
    import fcntl
    import struct
    import termios

    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 50, 200, 1600, 1000))
    stop = threading.Event()
    nbytes = [0]
    th = threading.Thread(target=drain, args=(master, stop, nbytes), daemon=True)
    th.start()
    os.environ["TERM"] = "xterm-256color"
    log_path = work / f"latency-{tag}.json"
    opt = InteractiveOptions(active=str(work / "pool.h5"), model=str(work / "reward.h5"),
                             output=str(out), acq=args.acq, n=args.answers + 1, seed=args.seed,
                             images=args.images, oracle=TeacherConfig(), think_s=args.think_s,
                             speculate=speculate, tty=os.ttyname(slave),
                             latency_log=str(log_path), size=args.size)
    t0 = time.perf_counter()
    res = run_interactive(opt)
    wall = time.perf_counter() - t0
    stop.set()
    th.join(1)
    os.close(slave)
    os.close(master)
    rec = json.loads(log_path.read_text())
    lat = np.asarray(res.latencies)
    tr = np.asarray(rec["transitions_s"]).reshape(-1, 2)
    print(f"\n[{tag}] load average {os.getloadavg()}, precision {args.precision}")
    print(f"[{tag}] {len(lat)} answers -> next query on screen (think time {args.think_s:g} s, "
          f"images: {args.images}, {nbytes[0] / 1e6:.1f} MB written to the terminal, "
          f"{wall:.0f} s wall)")
    print(f"  p50 {np.percentile(lat, 50):.3f} s   p95 {np.percentile(lat, 95):.3f} s   "
          f"max {lat.max():.3f} s   mean {lat.mean():.3f} s")
    if speculate:
        print(f"  speculation: {rec['speculation_hits']} of {len(rec['speculation_waits_s'])} "
              f"answers found their successor ready; wait for it p50 "
              f"{np.percentile(rec['speculation_waits_s'], 50):.3f} s, p95 "
              f"{np.percentile(rec['speculation_waits_s'], 95):.3f} s")
    if len(tr):
        print(f"  one transition (refit 1 epoch + pick over the pool): {len(tr)} computed, "
              f"refit p50 {np.median(tr[:, 0]):.3f} s, pick p50 {np.median(tr[:, 1]):.3f} s, "
              f"total p50 {np.median(tr.sum(1)):.3f} s, p95 {np.percentile(tr.sum(1), 95):.3f} s")
    return out, rec, lat


def verify(args, work: Path, tag: str = "speculative") -> int:
    """Recompute the session sequentially (in a fresh process: no threads ever ran there) and
    count the pairs shown that differ from it."""
    from oprl_cli.formats.labels import read_labels
    from oprl_cli.formats.pool import read_pool
    from oprl_cli.interactive.live import LiveLearner, labels_slice
    from oprl_cli.reward.model import configure_threads, load_reward_model
    from oprl_cli.reward.pool import load_dataset_checked

    configure_threads()
    from oprl_cli.reward.model import use_precision

    use_precision(args.precision)
    pool = read_pool(work / "pool.h5")
    ds, _ = load_dataset_checked(pool.dataset, pool.dataset_sha256, near=work / "pool.h5")
    lab = read_labels(work / f"live-{tag}.h5")
    n0 = len(read_labels(work / "initial.h5"))
    rows = labels_slice(lab, slice(n0, None))
    ref = LiveLearner(ds, pool, args.acq, load_reward_model(work / "reward.h5"), seed=args.seed)
    t0 = time.perf_counter()
    picks = ref.reference_picks(labels_slice(lab, slice(0, n0)), rows)
    bad = sum(int(picks[j] != int(rows.pair_index[j])) for j in range(len(rows)))
    print(f"\nverify: {len(rows) - bad} of {len(rows)} pairs shown equal the sequential "
          f"recomputation (one pass of refit + pick per answer in a fresh process, "
          f"{time.perf_counter() - t0:.0f} s)")
    return bad


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", default="/work/data/maze2d-umaze")
    ap.add_argument("--snippets", type=int, default=1000)
    ap.add_argument("--pairs", type=int, default=10_000)
    ap.add_argument("--members", type=int, default=7)
    ap.add_argument("--initial", type=int, default=5)
    ap.add_argument("--answers", type=int, default=20)
    ap.add_argument("--think-s", type=float, default=3.0)
    ap.add_argument("--acq", default="ensem-dis")
    ap.add_argument("--images", default="kitty", help="protocol the pty pretends to speak")
    ap.add_argument("--size", type=int, default=240)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--baseline", action="store_true", help="also run without speculation")
    ap.add_argument("--verify", action="store_true", help="check against a sequential "
                    "recomputation")
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--precision", default="float32", help="scoring precision: float32, "
                    "bfloat16 or auto")
    ap.add_argument("--busy", action="store_true", help="keep another core busy meanwhile")
    ap.add_argument("--device", default="cpu", help="where refits and picks run: cpu "
                    "(default), cuda or cuda:N")
    ap.add_argument("--verify-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    from oprl_cli.device import describe, use_device
    from oprl_cli.errors import OprlError

    try:
        dev = use_device(args.device)  # the process's: every fit and pick runs there
    except OprlError as e:  # no such device on this machine
        sys.exit(f"bench_live_latency: {e}")
    if args.verify_only:
        sys.exit(1 if verify(args, Path(args.workdir)) else 0)
    if not Path(args.dataset).exists():
        sys.exit(f"{args.dataset}: not found; make it with `oprl collect maze2d-umaze -o "
                 f"{args.dataset}`")
    import torch

    from oprl_cli.reward.model import configure_threads

    configure_threads()
    from oprl_cli.reward.model import use_precision

    use_precision(args.precision)
    busy = None
    if args.busy:
        import subprocess

        import atexit

        busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        atexit.register(busy.kill)
    print(f"machine: {os.cpu_count()} CPUs visible, {len(os.sched_getaffinity(0))} usable, "
          f"torch threads {torch.get_num_threads()}, device {describe(dev)}, load average "
          f"{os.getloadavg()}")
    work = Path(args.workdir or tempfile.mkdtemp(prefix="oprl-bench-live-"))
    work.mkdir(parents=True, exist_ok=True)
    setup(args, work)
    run(args, work, "speculative", True)
    if args.baseline:
        run(args, work, "sequential", False)
    if args.verify:
        import subprocess

        rc = subprocess.call([sys.executable, __file__, "--verify-only", "--workdir", str(work),
                              "--acq", args.acq, "--seed", str(args.seed),
                              "--precision", args.precision, "--device", args.device])
        if rc:
            sys.exit(rc)
    if busy is not None:
        busy.kill()
        busy.wait()
    print(f"\nload average at the end {os.getloadavg()}; files in {work}")


if __name__ == "__main__":
    main()
