"""AWR wall time: one training, and the degradation table's 9 trainings as one batch.

    python benchmarks/bench_awr_sweep.py DATASET [--iterations 3] [--what single,table]
        [--profile] [--full] [--device cpu]

DATASET: e.g. ``oprl collect maze2d-umaze --format hdf5 -o /tmp/umaze1m.h5`` (1M steps).

``single``: one AWR training (GT reward, seed 0) in four ways, timed in alternating windows of
one iteration each at the full data size: ``reference`` (autograd and torch.optim.SGD, the
phases in sequence: the code before the batched engine, with its data order), ``engine``
(stacked kernels with the hand-written backward pass, K = 1, phases in sequence),
``engine+threads`` (the actor phase beside the next critic phase in a second thread: the GIL
leaves that little), ``engine+overlap`` (the actor phase in a forked worker process: the
default).

``table``: the umaze degradation table's 3 rewards x 3 seeds as one batch of K = 9
(``oprl degradation``'s default) against the same 9 trained one after the other with the
single-run engine (``--batch-runs 1 --workers 1``; ``--workers 2`` halves that at best).

Each figure is the median seconds per iteration over ``--iterations`` windows, with the
process CPU seconds beside it, and the 400-iteration extrapolation (iterations cost the same
throughout: the work per iteration is fixed). ``uptime``'s load is printed: on a shared machine
the wall times are slower than on a quiet one. ``--profile`` prints cProfile's top entries of
two engine iterations. ``--full`` also runs the real thing: one 400-iteration training
(``train``) and the 400-iteration batched table (``run_degradation``, evaluation included).

``--device`` (default cpu; cuda or cuda:N): the runs are built and trained as ``oprl
train-policy --device`` builds and trains them (networks initialised on the CPU, then they and
the dataset's tensors moved there, every iteration run under it); ``--full`` uses it too. Off
the CPU the ``single`` variants are the reference and ``engine``: the compiled loop and the
overlapped phases (threads, a forked worker) are CPU machinery, which the engine does not use
there.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import io
import os
import pstats
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def load() -> str:
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    try:
        from oprl_cli.runtime import configure  # once main()'s start-up path exists

        configure()
    except ImportError:
        pass
    import torch

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--iterations", type=int, default=3, help="timed windows per variant")
    ap.add_argument("--what", default="single,table")
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--total", type=int, default=400, help="iterations to extrapolate to / run")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="AWR config fields, e.g. the paper preset's umaze choices: --set "
                         "recent_transitions=50000 --set critic_steps=513 --set actor_steps=1026")
    ap.add_argument("--device", default="cpu", help="where the runs train: cpu (default), "
                    "cuda or cuda:N")
    a = ap.parse_args()
    from oprl_cli.device import use_device
    from oprl_cli.errors import OprlError

    try:
        dev = use_device(a.device)  # the process's device: train() and run_degradation's too
    except OprlError as e:  # no such device on this machine
        sys.exit(f"bench_awr_sweep: {e}")
    # off the CPU, as oprl_cli.rl.train.train does: tensors made meanwhile default to the device
    with contextlib.nullcontext() if dev.type == "cpu" else torch.device(dev):
        run(a, dev)


def run(a, dev) -> None:
    import numpy as np
    import torch

    from oprl_cli.device import describe
    from oprl_cli.formats.dataset import read_dataset
    from oprl_cli.relabelling import relabel
    from oprl_cli.rl.awr_batched import AWREngine
    from oprl_cli.rl.data import ReplayBuffer
    from oprl_cli.runtime import set_threads, tune_allocator
    from oprl_cli.rl.train import _move_to, build, make_config

    what = set(a.what.split(","))
    set_threads(1)
    tune_allocator()
    base = read_dataset(a.dataset)
    print(f"dataset {a.dataset}: {len(base):,} transitions; torch threads 1; device "
          f"{describe(dev)}; {load()}", flush=True)
    sets = {}
    for kv in a.set:
        k, _, v = kv.partition("=")
        sets[k] = int(v) if v.lstrip("-").isdigit() else float(v)
    cfg = make_config("awr", sets)
    print(f"AWR config: {sets or 'defaults'}; critic_steps {cfg.critic_steps}, actor_steps "
          f"{cfg.actor_steps}, recent_transitions {cfg.recent_transitions}")
    conds = {c: relabel(base, c) for c in ("gt", "avg", "zero")}

    def make(ds, seed):
        torch.manual_seed(seed)
        with torch.device("cpu"):  # initialised on the CPU's generator, as train() does
            algo, spaces, norm = build("awr", ds, cfg)
        buf = ReplayBuffer(ds, norm, spaces, cfg.recent_transitions)
        if dev.type != "cpu":
            _move_to(dev, algo, buf)
        return algo, buf

    def report(name, walls, cpus, k=1):
        w, c = statistics.median(walls), statistics.median(cpus)
        print(f"  {name:16s} {w:7.3f} s/iteration wall ({c:6.3f} s CPU) -> {a.total} "
              f"iterations: {w * a.total / 60:6.1f} min wall"
              + (f" for {k} runs" if k > 1 else ""), flush=True)
        return w

    def timed(fn):
        t, c = time.perf_counter(), time.process_time()
        fn()
        return time.perf_counter() - t, time.process_time() - c

    if "single" in what:
        print(f"one training (GT, seed 0), {a.iterations} alternating windows; {load()}")
        ref_algo, ref_buf = make(conds["gt"], 0)
        ref_algo.use_engine = False
        ref_algo.prepare(ref_buf)
        engines = {}
        for name, ov, loop in (("engine", "off", "torch"), ("engine+threads", "thread", "torch"),
                               ("engine+overlap", "process", "torch"),
                               ("compiled", "off", "compiled"),
                               ("compiled+threads", "thread", "compiled"),
                               ("compiled+overlap", "process", "compiled")):
            if dev.type != "cpu" and (ov, loop) != ("off", "torch"):
                continue  # CPU machinery (see the module docstring)
            algo, buf = make(conds["gt"], 0)
            engines[name] = AWREngine([algo], [buf], overlap=ov, step_loop=loop)
        variants = {"reference": lambda: ref_algo.train_unit(ref_buf),
                    **{n: (lambda e=e: e.train_unit(None)) for n, e in engines.items()}}
        for f in variants.values():  # warm-up: the first value pass
            f()
        times = {n: ([], []) for n in variants}
        for _ in range(a.iterations):
            for n, f in variants.items():
                w, c = timed(f)
                times[n][0].append(w)
                times[n][1].append(c)
        res = {n: report(n, *times[n]) for n in variants}
        print("  speed-up over the reference: " + ", ".join(
            f"{n} {res['reference'] / res[n]:.2f}x" for n in engines) + f"; {load()}")
        for n, e in engines.items():
            tm = e.timing
            print(f"  {n} phase totals (s): critic {tm['critic']:.2f}, values {tm['values']:.2f}"
                  f", actor {tm['actor']:.2f}, iterations {tm['unit']:.2f}")
        if a.profile:
            e = engines["engine"]
            pr = cProfile.Profile()
            pr.enable()
            for _ in range(2):
                e.train_unit(None)
            pr.disable()
            s = io.StringIO()
            pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(15)
            print("  cProfile, 2 iterations of the engine (K = 1, sequential), by own time:")
            print("\n".join("    " + ln for ln in s.getvalue().splitlines()
                            if ln.strip())[:4000])
        del ref_algo, engines, variants

    if "table" in what:
        print(f"degradation table: 3 rewards x 3 seeds, {a.iterations} alternating windows; "
              f"{load()}")
        runs = [make(conds[c], s) for c in ("gt", "avg", "zero") for s in range(3)]
        batch = AWREngine([r[0] for r in runs], [r[1] for r in runs])
        solo_algo, solo_buf = make(conds["gt"], 0)
        solo = AWREngine([solo_algo], [solo_buf])
        batch.train_unit(None)
        solo.train_unit(None)
        tb, ts = ([], []), ([], [])
        for _ in range(a.iterations):
            for acc, f in ((tb, lambda: batch.train_unit(None)), (ts, lambda: solo.train_unit(None))):
                w, c = timed(f)
                acc[0].append(w)
                acc[1].append(c)
        wb = report("batch of 9", *tb, k=9)
        w1 = report("one run", *ts)
        print(f"  9 separate runs one after the other: {9 * w1 * a.total / 60:.1f} min; "
              f"the batch is {9 * w1 / wb:.2f}x faster; {load()}")
        tm = batch.timing
        print(f"  batch phase totals (s): critic {tm['critic']:.2f}, values {tm['values']:.2f}, "
              f"actor {tm['actor']:.2f}, iterations {tm['unit']:.2f}")
        del runs, batch, solo

    if a.full:
        import tempfile

        from oprl_cli.rl.degradation import run_degradation
        from oprl_cli.rl.train import train

        print(f"full runs, {a.total} iterations; {load()}", flush=True)
        t = time.perf_counter()
        train(conds["gt"], "awr", config=sets, total=a.total, seed=0, threads=1)
        print(f"  one training: {(time.perf_counter() - t) / 60:.2f} min wall; {load()}",
              flush=True)
        with tempfile.TemporaryDirectory() as wd:
            t = time.perf_counter()
            res = run_degradation(a.dataset, algo="awr", seeds=3, workers=None, total=a.total,
                                  config=sets, work_dir=wd)
            print(f"  degradation table (batched, evaluation included): "
                  f"{(time.perf_counter() - t) / 60:.2f} min wall; degradation "
                  f"{res.degradation_pct:.1f}%; GT {res.table['gt']['mean']:.1f}, Avg "
                  f"{res.table['avg']['mean']:.1f}, Zero {res.table['zero']['mean']:.1f}, "
                  f"Random {res.random['mean']:.1f}; {load()}", flush=True)
    np.random.seed(0)


if __name__ == "__main__":
    main()
