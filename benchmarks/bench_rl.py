"""Gradient steps per second of oprl's offline RL algorithms, and one full AWR run's wall time.

    python benchmarks/bench_rl.py [--threads N] [--seconds 1] [--repeats 8] [--dataset PATH]
                                  [--precision float32|bfloat16|both]

Part 1: each algorithm's training step (``train_unit``: draw a batch, one ``update``) at batch
256 with 256x256 networks on synthetic halfcheetah-sized data (17-D observations, 6-D actions):
best and median of ``--repeats`` timed windows of ``--seconds`` each after a warm-up. On a
shared machine the best window is the closest to the uncontended speed. For AWR (whose
``train_unit`` is a whole iteration) a step is one ``update``: one critic and one actor step.
d3rlpy 2.8.1 was measured on this kind of machine at BC 198, IQL 70, AWAC 67, CQL 12.6 and BCQ
4.9 steps/s (BCQ with 100 action samples, d3rlpy's default); the goal is >= 3x each (BEAR: no
reference measured). Those constants are old single measurements:
``benchmarks/bench_vs_d3rlpy.py`` runs d3rlpy itself, in its own venv, in windows alternating
with oprl's at equal work, and is the one to quote. ``--precision`` sets the ``precision``
option of the algorithms that have one (BC, IQL, CQL; "both": a row for each, timed in
alternating windows). The "cpu" column is the best window's steps per second of this process's
CPU time: with one thread, about the uncontended speed when other work shares the cores.

Part 2: the wall time of one full AWR run with the paper's defaults (128-64 networks, 400
iterations of 500 critic + 1,000 actor steps, TD(lambda) targets recomputed over the dataset
every iteration) on a 1M-transition dataset (``--dataset``, default /work/data/maze2d-umaze if it
exists, else synthetic maze-sized data), *estimated* from ``--iterations`` measured iterations.

Timings drift up to 2x between runs on shared machines; the load average is printed with the
results. Compare numbers from one run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from oprl_cli import runtime  # noqa: E402

runtime.configure()  # the process settings `oprl` chooses, before torch is imported

import numpy as np  # noqa: E402

D3RLPY = {"bc": 198.0, "iql": 70.0, "awr": 67.0, "cql": 12.6, "bcq": 4.9}  # awr vs AWAC
D3RLPY_NAME = {"bc": "BC", "iql": "IQL", "awr": "AWAC", "cql": "CQL", "bcq": "BCQ"}


def synthetic(T: int, obs_dim: int, act_dim: int, ep_len: int, seed: int = 0):
    from oprl_cli.formats.dataset_type import Dataset

    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(T, obs_dim)).astype(np.float32)
    nxt = np.roll(obs, -1, 0)
    acts = rng.uniform(-1, 1, (T, act_dim)).astype(np.float32)
    tout = np.zeros(T, bool)
    tout[ep_len - 1::ep_len] = True
    tout[-1] = True
    box = {"type": "box", "shape": [act_dim], "low": [-1.0] * act_dim, "high": [1.0] * act_dim}
    return Dataset(obs, acts, rng.normal(size=T).astype(np.float32), np.zeros(T, bool), tout,
                   nxt, {}, {"name": "synthetic", "action_space": box})


def has_precision(algo: str) -> bool:
    from dataclasses import fields

    from oprl_cli.rl.train import algorithm_classes

    return any(f.name == "precision" for f in fields(algorithm_classes(algo)[1]))


def overrides(algo: str, precision: str | None = None) -> dict:
    """Config overrides of the timed setting: batch 256, every network 256x256."""
    h = [256, 256]
    if algo == "awr":
        over = {"actor_hidden": h, "critic_hidden": h}
    elif algo in ("bcq", "bear"):  # every network 256x256, the VAE too (d3rlpy's default)
        over = {"actor_hidden": h, "critic_hidden": h, "vae_hidden": h}
        if algo == "bear":
            over["warmup_steps"] = 0  # time the full step (actor on Q + MMD), not the warm-up
    else:
        over = {"hidden": h}
    over["batch_size"] = 256
    if precision is not None and has_precision(algo):
        over["precision"] = precision
    return over


def make_stepper(algo: str, ds, precision: str | None = None, device=None):
    """A closure doing one ``update`` on a fresh batch of ``algo`` (256x256 networks).

    ``device`` (default the CPU): off the CPU the networks (built on the CPU) and the dataset's
    tensors are moved there, as the training driver moves them, and each step runs under that
    default device, as ``oprl train-policy --device`` runs its steps (batch indices and random
    draws are then made on the device). Every update returns its losses as Python floats, so a
    step ends when the device has finished it."""
    import torch

    from oprl_cli.rl.data import ReplayBuffer
    from oprl_cli.rl.train import _move_to, build, make_config

    torch.manual_seed(0)
    a, sp, nm = build(algo, ds, make_config(algo, overrides(algo, precision)))
    buf = ReplayBuffer(ds, nm, sp)
    dev = torch.device("cpu" if device is None else device)
    if dev.type != "cpu":
        _move_to(dev, a, buf)
    if algo == "awr":
        targets = torch.randn(len(buf)).to(dev)
        weights = (torch.rand(len(buf)) * 2).to(dev)

        def step():
            idx = buf.sample_indices(256)
            a.update(buf.batch(idx, target=targets.index_select(0, idx),
                               weight=weights.index_select(0, idx)))
    else:
        def step():  # one step of the training loop: a.update(buf.sample(256)) or leaner
            a.train_unit(buf)
    if dev.type == "cpu":
        return step

    def step_on_device():
        with torch.device(dev):
            step()
    return step_on_device


def time_window(step, seconds: float) -> float:
    return timed_window(step, seconds)[0]


def timed_window(step, seconds: float) -> tuple[float, float]:
    """(steps per wall-clock second, steps per second of this process's CPU time)."""
    n = 0
    t0 = time.perf_counter()
    c0 = time.process_time()
    while True:
        step()
        n += 1
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n / dt, n / max(time.process_time() - c0, 1e-9)


def steps_per_second(algo: str, ds, seconds: float, repeats: int,
                     precisions: list[str | None]) -> list[tuple[float, float, float]]:
    """(best, median, cpu) rates over ``repeats`` windows of ``seconds`` after a warm-up, for
    each precision; the precisions' windows alternate (drift hits all alike). ``cpu``: steps
    per CPU-second in the window of the best rate."""
    steps = [make_stepper(algo, ds, p) for p in precisions]
    for step in steps:
        time_window(step, min(seconds, 1.0))  # warm-up
    rates: list[list[tuple[float, float]]] = [[] for _ in steps]
    for _ in range(repeats):
        for r, step in zip(rates, steps):
            r.append(timed_window(step, seconds))
    return [(max(r)[0], statistics.median(x[0] for x in r), max(r)[1]) for r in rates]


def awr_full_run(path: str | None, iterations: int) -> dict:
    from oprl_cli.formats.dataset import read_dataset
    from oprl_cli.rl.data import ReplayBuffer
    from oprl_cli.rl.train import build, make_config

    if path:
        t0 = time.perf_counter()
        ds = read_dataset(path)
        read_s = time.perf_counter() - t0
        name = path
    else:
        ds = synthetic(1_000_000, 4, 2, 300)
        read_s = 0.0
        name = "synthetic 1M x 4-D obs, 2-D actions, 300-step episodes"
    cfg = make_config("awr", {})
    a, sp, nm = build("awr", ds, cfg)
    buf = ReplayBuffer(ds, nm, sp)
    a.prepare(buf)
    t0 = time.perf_counter()
    a.train_unit(buf)  # first iteration also computes the initial targets
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(iterations):
        a.train_unit(buf)
    per_iter = (time.perf_counter() - t0) / iterations
    t0 = time.perf_counter()
    a.returns(buf)
    pass_s = time.perf_counter() - t0
    total = 400
    return {"dataset": name, "transitions": len(ds), "read_s": read_s, "first_iter_s": first,
            "iter_s": per_iter, "value_pass_s": pass_s,
            "estimated_full_run_s": read_s + first + (total - 1) * per_iter,
            "measured_iterations": iterations + 1}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=0, help="torch threads; 0 (default): what "
                    "`oprl train-policy` uses (1 thread)")
    ap.add_argument("--seconds", type=float, default=1.0, help="length of one timed window")
    ap.add_argument("--repeats", type=int, default=8, help="timed windows per algorithm")
    ap.add_argument("--algos", default="bc,iql,awr,cql,bcq,bear")
    ap.add_argument("--dataset", default=None, help="1M dataset for the AWR run (default: "
                    "/work/data/maze2d-umaze when present, else synthetic)")
    ap.add_argument("--iterations", type=int, default=3, help="AWR iterations to time")
    ap.add_argument("--skip-full-run", action="store_true")
    ap.add_argument("--precision", default="float32", choices=["float32", "bfloat16", "both"],
                    help="`precision` of BC, IQL and CQL (default float32); both: one row each")
    args = ap.parse_args()

    from oprl_cli.runtime import set_threads, tune_allocator
    from oprl_cli.rl.train import default_threads

    tune_allocator()  # as `oprl train-policy` does

    def threads_for(algo):
        return set_threads(args.threads if args.threads > 0 else default_threads(algo))

    load = os.getloadavg()
    print(f"cores {os.cpu_count()}; load average at start {load[0]:.2f} {load[1]:.2f} "
          f"{load[2]:.2f}; OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', '(unset)')}")
    ds = synthetic(100_000, 17, 6, 1000)
    print("\ngradient steps per second, batch 256, 256x256 networks (best / median of "
          f"{args.repeats} windows of {args.seconds:g} s)")
    print(f"{'algo':6} {'precision':>9} {'threads':>7} {'best':>8} {'median':>8} {'cpu':>8}   "
          f"{'d3rlpy 2.8.1':>14} {'ratio':>6}  goal 3x")
    wanted = ["float32", "bfloat16"] if args.precision == "both" else [args.precision]
    for algo in args.algos.split(","):
        nt = threads_for(algo)
        precs: list[str | None] = list(wanted) if has_precision(algo) else [None]
        rows = steps_per_second(algo, ds, args.seconds, args.repeats, precs)
        for prec, (best, med, cpu) in zip(precs, rows):
            ref = D3RLPY.get(algo)
            ratio = best / ref if ref else float("nan")
            ok = "-" if not ref else ("yes" if ratio >= 3 else "NO")
            print(f"{algo:6} {prec or '-':>9} {nt:7d} {best:8.1f} {med:8.1f} {cpu:8.1f}   "
                  f"{D3RLPY_NAME.get(algo, '-'):>8} {ref or float('nan'):5.1f} {ratio:6.2f}  {ok}")
    print("(awr: one update = 1 critic + 1 actor step; compared with d3rlpy's AWAC)")
    load = os.getloadavg()
    print(f"load average after the step timings {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    if not args.skip_full_run:
        path = args.dataset
        if path is None and Path("/work/data/maze2d-umaze").exists():
            path = "/work/data/maze2d-umaze"
        threads_for("awr")
        r = awr_full_run(path, args.iterations)
        print(f"\nfull AWR run (paper defaults, 400 iterations) on {r['dataset']} "
              f"({r['transitions']:,} transitions):")
        print(f"  read dataset {r['read_s']:.1f} s; first iteration {r['first_iter_s']:.2f} s; "
              f"then {r['iter_s']:.2f} s per iteration ({r['measured_iterations']} measured); "
              f"one value pass over the dataset {r['value_pass_s']:.2f} s")
        print(f"  ESTIMATED full run: {r['estimated_full_run_s'] / 60:.1f} min "
              f"(= read + first + 399 x per-iteration; not a measured full run)")


if __name__ == "__main__":
    main()
