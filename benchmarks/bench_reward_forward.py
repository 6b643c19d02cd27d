"""Reward-model speed: batched forward pass vs the machine's matmul rate, and one live round.

Prints
  * the per-state forward rate of a 7-member ensemble of the paper's MLP (512-256-128-64-32-1)
    over 50,000 states (member-states per second and GFLOP/s), for both forward backends;
  * the plain matmul rate measured in the same run, interleaved with the forward timings: the
    network's dominant layer shape (2048x512 @ 512x256) repeated until it does the same FLOPs
    as the forward pass, and one big 14336x512 @ 512x256 product; and their ratio;
  * one active-learning round as the live loop does it: a 1-epoch warm-started refit
    (``fit_reward(..., init=model)``) on 15 labelled 50-step pairs, then rescoring 1,000
    snippets x 50 steps with all 7 members (goal: refit + rescore <= 1 s on 2 cores).

Timings are medians over ``--repeat`` interleaved runs; the load average is printed because
this machine is shared. Usage::

    python benchmarks/bench_reward_forward.py                # maze2d-umaze, 200k steps
    python benchmarks/bench_reward_forward.py --dataset data/maze2d-umaze.h5
    OPRL_THREADS=1 python benchmarks/bench_reward_forward.py  # single-threaded torch
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from oprl_cli import runtime  # noqa: E402

runtime.configure()  # the process settings `oprl` chooses, before torch is imported


def med(ts):
    return statistics.median(ts)


def timeit(fn, repeat):
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def load_dataset(args):
    if args.dataset:
        from oprl_cli.formats.dataset import read_dataset

        return read_dataset(args.dataset)
    try:
        from oprl_cli.collect import collect
    except ImportError:  # pragma: no cover - collect not available
        collect = None
    if collect is not None:
        t = time.perf_counter()
        ds = collect("maze2d-umaze", steps=args.steps, seed=0)
        print(f"dataset: maze2d-umaze collected, {len(ds)} steps in "
              f"{time.perf_counter() - t:.1f} s")
        return ds
    from oprl_cli.formats.dataset import Dataset

    rng = np.random.default_rng(0)
    T = args.steps
    obs = rng.normal(size=(T, 4)).astype(np.float32)
    tout = np.zeros(T, bool)
    tout[999::1000] = True
    rew = np.exp(-np.linalg.norm(obs[:, :2] - 1, axis=1)).astype(np.float32)
    print("dataset: synthetic (oprl_cli.collect not available)")
    return Dataset(obs, rng.uniform(-1, 1, (T, 2)).astype(np.float32), rew, np.zeros(T, bool),
                   tout, obs.copy(), {}, {"name": "synthetic"})


def snippet_starts(ds, n, L, rng):
    """Random snippet starts that stay inside an episode."""
    st, en = ds.episode_starts, ds.episode_ends
    ok = np.flatnonzero(en - st >= L)
    e = rng.choice(ok, n)
    return st[e] + (rng.random(n) * (en[e] - st[e] - L + 1)).astype(np.int64)


def oracle(ds, sa, sb, L):
    from oprl_cli.formats.labels import Labels

    c = np.concatenate([[0.0], np.cumsum(ds.rewards, dtype=np.float64)])
    ra, rb = c[sa + L] - c[sa], c[sb + L] - c[sb]
    n = len(sa)
    return Labels(dataset="bench", dataset_sha256="", pool_sha256=None, start_a=sa, start_b=sb,
                  length=np.full(n, L), pair_index=np.full(n, -1),
                  label=np.where(ra >= rb, 0, 1).astype(np.int8), teacher=["oracle:gt"] * n,
                  time=np.zeros(n))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", help="dataset path or Minari id (default: collect maze2d-umaze)")
    ap.add_argument("--steps", type=int, default=200_000, help="steps to collect")
    ap.add_argument("--states", type=int, default=50_000)
    ap.add_argument("--members", type=int, default=7)
    ap.add_argument("--chunk", type=int, default=2048)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--snippets", type=int, default=1000)
    ap.add_argument("--length", type=int, default=50)
    ap.add_argument("--pairs", type=int, default=15)
    args = ap.parse_args()

    import torch

    from oprl_cli.reward import RewardConfig, RewardModel, fit_reward
    from oprl_cli.reward.model import available_cpus, configure_threads

    threads = configure_threads()
    print(f"torch {torch.__version__}, {threads} intra-op threads, {available_cpus()} CPUs, "
          f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', '(unset)')}, load average "
          f"{os.getloadavg()[0]:.2f} at start")
    ds = load_dataset(args)
    rng = np.random.default_rng(0)
    obs = ds.observations[rng.choice(len(ds), args.states, replace=len(ds) < args.states)]
    cfg = RewardConfig(members=args.members)
    model = RewardModel.create(cfg, ds.obs_dim, ds.act_dim, seed=0)
    sizes = [model.in_dim, *cfg.hidden, 1]
    flop_state = 2 * sum(a * b for a, b in zip(sizes[:-1], sizes[1:]))
    flops = flop_state * args.states * args.members

    # ---- forward vs matmul, interleaved -------------------------------------------------------
    a = torch.randn(2048, 512)
    b = torch.randn(512, 256)
    big = torch.randn(14336, 512)
    n_mm = max(1, round(flops / (2 * 2048 * 512 * 256)))

    def mm_same_flops():
        for _ in range(n_mm):
            torch.mm(a, b)

    fwd = {"loop": [], "bmm": []}
    mm, mmbig = [], []
    model.state_rewards(obs[:4096])
    model.state_rewards(obs[:4096], backend="bmm")
    mm_same_flops()
    for _ in range(args.repeat):
        for be in fwd:
            fwd[be] += timeit(lambda: model.state_rewards(obs, chunk=args.chunk, backend=be), 1)
        mm += timeit(mm_same_flops, 1)
        mmbig += timeit(lambda: torch.mm(big, b), 1)
    mm_rate = n_mm * 2 * 2048 * 512 * 256 / med(mm) / 1e9
    big_rate = 2 * 14336 * 512 * 256 / med(mmbig) / 1e9
    print(f"\nforward: {args.members} members x {args.states} states, "
          f"{flop_state / 1e3:.0f} kFLOP per state-member, {flops / 1e9:.1f} GFLOP, "
          f"chunk {args.chunk}")
    for be, ts in fwd.items():
        t = med(ts)
        print(f"  backend {be:4s}: {t:.3f} s  {args.states * args.members / t / 1e6:.3f} M "
              f"member-states/s  ({args.states / t / 1e6:.3f} M states/s x {args.members}) "
              f"{flops / t / 1e9:.1f} GFLOP/s  = {flops / t / 1e9 / mm_rate:.2f} x matmul")
    print(f"  plain matmul, same FLOPs (2048x512 @ 512x256 x {n_mm}): {med(mm):.3f} s  "
          f"{mm_rate:.1f} GFLOP/s")
    print(f"  plain matmul, one 14336x512 @ 512x256: {big_rate:.1f} GFLOP/s")

    # ---- one live round: warm refit on 15 pairs + rescore 1,000 snippets ----------------------
    L = args.length
    sa, sb = snippet_starts(ds, 5, L, rng), snippet_starts(ds, 5, L, rng)
    m0, _ = fit_reward(ds, oracle(ds, sa, sb, L), RewardConfig(members=args.members), seed=0)
    sa, sb = snippet_starts(ds, args.pairs, L, rng), snippet_starts(ds, args.pairs, L, rng)
    lab15 = oracle(ds, sa, sb, L)
    pool_rows = (snippet_starts(ds, args.snippets, L, rng)[:, None] + np.arange(L)).reshape(-1)
    pool_obs = ds.observations[pool_rows]
    one = RewardConfig(members=args.members, epochs=1)
    fit_reward(ds, lab15, one, seed=1, init=m0)  # warm-up (first-call allocations)
    refit, rescore, total = [], [], []
    for r in range(args.repeat):
        t0 = time.perf_counter()
        m1, met = fit_reward(ds, lab15, one, seed=1 + r, init=m0)
        t1 = time.perf_counter()
        m1.state_rewards(pool_obs)
        t2 = time.perf_counter()
        refit.append(t1 - t0)
        rescore.append(t2 - t1)
        total.append(t2 - t0)
    print(f"\nround: refit 1 epoch on {args.pairs} pairs x {L} steps (init=model, batch "
          f"{one.batch_size}, {met['steps']} Adam steps) + rescore {args.snippets} snippets x "
          f"{L} steps x {args.members} members")
    print(f"  refit   median {med(refit):.3f} s  (min {min(refit):.3f})")
    print(f"  rescore median {med(rescore):.3f} s  (min {min(rescore):.3f})")
    print(f"  total   median {med(total):.3f} s  (min {min(total):.3f})  goal <= 1 s: "
          f"{'met' if med(total) <= 1.0 else 'NOT met'}")
    print(f"\nload average {os.getloadavg()[0]:.2f} at end (2 cores shared)")


if __name__ == "__main__":
    main()
