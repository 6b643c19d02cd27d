"""Reward-model speed: batched forward pass vs the machine's matmul rate, and one live round.

Prints
  * the per-state forward rate of a 7-member ensemble of the paper's MLP (512-256-128-64-32-1)
    over 50,000 states (member-states per second and GFLOP/s), for both forward backends;
  * the plain matmul rate measured in the same run, interleaved with the forward timings: the
    network's dominant layer shape (2048x512 @ 512x256) repeated until it does the same FLOPs
    as the forward pass, and one big 14336x512 @ 512x256 product; and their ratio;
  * one active-learning round as the live loop does it: a 1-epoch warm-started refit
    (``fit_reward(..., init=model)``) on 15 labelled 50-step pairs, then rescoring 1,000
    snippets x 50 steps with all 7 members (goal: refit + rescore <= 1 s on 2 cores);
  * with ``--precision float32,bfloat16``: the forward pass and the rescore in each precision,
    interleaved, and whether this CPU multiplies bfloat16 natively (AMX / AVX512-BF16);
  * with ``--agreement``: how far bfloat16 scoring is from float32 on the default pool (1,000
    snippets, 10,000 candidate pairs) for models fitted on 5, 10, 20 and 40 oracle labels
    (the query ``search`` picks, top-10 overlap, Spearman correlation of the pair scores and of
    the snippet returns, largest return error) and in relabelling (posterior-mean rewards of
    ``--states`` states: largest error relative to the rewards' spread, Spearman correlation).

Timings are medians over ``--repeat`` interleaved runs; the load average is printed because
this machine is shared. Usage::

    python benchmarks/bench_reward_forward.py                # maze2d-umaze, 200k steps
    python benchmarks/bench_reward_forward.py --dataset data/maze2d-umaze.h5
    OPRL_THREADS=1 python benchmarks/bench_reward_forward.py  # single-threaded torch
    python benchmarks/bench_reward_forward.py --dataset umaze.h5 --precision float32,bfloat16 \
        --agreement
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
        from oprl_cli.collectors import collect
    except ImportError:  # pragma: no cover - collect not available
        collect = None
    if collect is not None:
        t = time.perf_counter()
        ds = collect("maze2d-umaze", steps=args.steps, seed=0)
        print(f"dataset: maze2d-umaze collected, {len(ds)} steps in "
              f"{time.perf_counter() - t:.1f} s")
        return ds
    from oprl_cli.formats.dataset_type import Dataset

    rng = np.random.default_rng(0)
    T = args.steps
    obs = rng.normal(size=(T, 4)).astype(np.float32)
    tout = np.zeros(T, bool)
    tout[999::1000] = True
    rew = np.exp(-np.linalg.norm(obs[:, :2] - 1, axis=1)).astype(np.float32)
    print("dataset: synthetic (oprl_cli.collectors not available)")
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
    ap.add_argument("--precision", default="float32",
                    help="comma-separated precisions to time (float32, bfloat16)")
    ap.add_argument("--agreement", action="store_true",
                    help="measure bfloat16 vs float32 agreement on the default pool")
    ap.add_argument("--pool-pairs", type=int, default=10_000, help="candidate pairs (agreement)")
    ap.add_argument("--skip-timing", action="store_true", help="only the agreement section")
    args = ap.parse_args()

    import torch

    from oprl_cli.reward.fit import fit_reward
    from oprl_cli.reward.model import RewardConfig, RewardModel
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

    from oprl_cli.reward.model import native_bfloat16

    precs = [p.strip() for p in args.precision.split(",") if p.strip()]
    print(f"bfloat16 native on this CPU (AMX or AVX512-BF16): {native_bfloat16('cpu')}")
    if args.skip_timing:
        agreement(ds, args)
        return

    # ---- forward vs matmul, interleaved -------------------------------------------------------
    a = torch.randn(2048, 512)
    b = torch.randn(512, 256)
    big = torch.randn(14336, 512)
    n_mm = max(1, round(flops / (2 * 2048 * 512 * 256)))

    def mm_same_flops():
        for _ in range(n_mm):
            torch.mm(a, b)

    fwd = {(be, p): [] for p in precs for be in ("loop", "bmm")}
    mm, mmbig = [], []
    for be, p in fwd:
        model.state_rewards(obs[:4096], backend=be, precision=p)
    mm_same_flops()
    for _ in range(args.repeat):
        for be, p in fwd:
            fwd[be, p] += timeit(lambda: model.state_rewards(obs, chunk=args.chunk, backend=be,
                                                             precision=p), 1)
        mm += timeit(mm_same_flops, 1)
        mmbig += timeit(lambda: torch.mm(big, b), 1)
    mm_rate = n_mm * 2 * 2048 * 512 * 256 / med(mm) / 1e9
    big_rate = 2 * 14336 * 512 * 256 / med(mmbig) / 1e9
    print(f"\nforward: {args.members} members x {args.states} states, "
          f"{flop_state / 1e3:.0f} kFLOP per state-member, {flops / 1e9:.1f} GFLOP, "
          f"chunk {args.chunk}")
    for (be, p), ts in fwd.items():
        t = med(ts)
        print(f"  backend {be:4s} {p:8s}: {t:.3f} s  {args.states * args.members / t / 1e6:.3f} M "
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
    refit, rescore, total = [], {p: [] for p in precs}, {p: [] for p in precs}
    for r in range(args.repeat):
        t0 = time.perf_counter()
        m1, met = fit_reward(ds, lab15, one, seed=1 + r, init=m0)
        t1 = time.perf_counter()
        refit.append(t1 - t0)
        for p in precs:
            t2 = time.perf_counter()
            m1.state_rewards(pool_obs, precision=p)
            rescore[p].append(time.perf_counter() - t2)
            total[p].append(t1 - t0 + rescore[p][-1])
    print(f"\nround: refit 1 epoch on {args.pairs} pairs x {L} steps (init=model, batch "
          f"{one.batch_size}, {met['steps']} Adam steps) + rescore {args.snippets} snippets x "
          f"{L} steps x {args.members} members")
    print(f"  refit   median {med(refit):.3f} s  (min {min(refit):.3f})")
    for p in precs:
        print(f"  rescore {p:8s} median {med(rescore[p]):.3f} s  (min {min(rescore[p]):.3f})")
        print(f"  total   {p:8s} median {med(total[p]):.3f} s  (min {min(total[p]):.3f})  "
              f"goal <= 1 s: {'met' if med(total[p]) <= 1.0 else 'NOT met'}")
    print(f"\nload average {os.getloadavg()[0]:.2f} at end (2 cores shared)")
    if args.agreement:
        agreement(ds, args)


def spearman(a, b) -> float:
    """Spearman rank correlation (average ranks for ties)."""
    def ranks(x):
        x = np.asarray(x, np.float64)
        order = np.argsort(x, kind="stable")
        r = np.empty(len(x))
        r[order] = np.arange(len(x))
        _, inv, cnt = np.unique(x, return_inverse=True, return_counts=True)
        sums = np.bincount(inv, r)
        return sums[inv] / cnt[inv]
    ra, rb = ranks(a), ranks(b)
    ra -= ra.mean()
    rb -= rb.mean()
    den = np.sqrt((ra ** 2).sum() * (rb ** 2).sum())
    return float((ra * rb).sum() / den) if den > 0 else float("nan")


def agreement(ds, args) -> None:
    """bfloat16 vs float32 on the default pool and in relabelling (see the module docstring)."""
    from oprl_cli.reward.fit import fit_reward
    from oprl_cli.reward.model import RewardConfig
    from oprl_cli.reward.pool import PoolSpec, pool_for_dataset
    from oprl_cli.reward.select import pool_returns, search
    from oprl_cli.reward.acquisition import score_pairs

    spec = PoolSpec(length=args.length, snippets=args.snippets, pairs=args.pool_pairs, heldout=200,
                    seed=0).validate()
    pool = pool_for_dataset(ds, spec, "bench", "")
    rng = np.random.default_rng(1)
    print(f"\nagreement bfloat16 vs float32: pool of {pool.num_snippets} snippets, "
          f"{pool.num_pairs:,} pairs; models fitted on oracle labels of random pool pairs")
    same_all = 0
    rows = []
    for n_lab in (5, 10, 20, 40):
        idx = rng.choice(pool.num_pairs, n_lab, replace=False)
        sa, sb, ln = pool.pair_rows(idx)
        model, _ = fit_reward(ds, oracle(ds, sa, sb, int(ln[0])),
                              RewardConfig(members=args.members), seed=n_lab)
        from oprl_cli.reward import model as rm

        ret = {}
        for p in ("float32", "bfloat16"):
            old = rm.DEFAULT_PRECISION
            rm.use_precision(p)
            try:
                ret[p] = pool_returns(model, ds, pool, seed=0)
                res = search(model, ds, pool, "ensem-dis", 10, exclude=idx, seed=n_lab)
                info = search(model, ds, pool, "ensem-info", 10, exclude=idx, seed=n_lab)
            finally:
                rm.use_precision(old)
            ret[p] = (ret[p], res, info)
        (r32, d32, i32), (r16, d16, i16) = ret["float32"], ret["bfloat16"]
        sc32 = score_pairs(r32, pool.pairs, "info")
        sc16 = score_pairs(r16, pool.pairs, "info")
        err = np.abs(r16 - r32).max() / (r32.max() - r32.min())
        same = int(d32.idx[0] == d16.idx[0]) + int(i32.idx[0] == i16.idx[0])
        same_all += same
        print(f"  {n_lab:2d} labels: chosen query identical: ensem-dis "
              f"{d32.idx[0] == d16.idx[0]}, ensem-info {i32.idx[0] == i16.idx[0]}; top-10 "
              f"overlap dis {len(set(d32.idx) & set(d16.idx))}/10, info "
              f"{len(set(i32.idx) & set(i16.idx))}/10; Spearman of info scores "
              f"{spearman(sc32, sc16):.5f}, of snippet returns "
              f"{np.mean([spearman(a, b) for a, b in zip(r32, r16)]):.6f}; largest return "
              f"error {100 * err:.3f}% of their range")
        rows.append(same)
    print(f"  chosen query identical in {same_all} of {2 * len(rows)} searches")
    # relabelling: posterior-mean rewards of --states states
    obs = ds.observations[np.random.default_rng(2).choice(len(ds), args.states)]
    m32 = model.mean_rewards(obs, precision="float32")
    m16 = model.mean_rewards(obs, precision="bfloat16")
    spread = m32.max() - m32.min()
    rel = np.abs(m16 - m32) / np.maximum(np.abs(m32), 1e-12)
    print(f"  relabel ({args.states:,} states, model of 40 labels): largest error "
          f"{100 * np.abs(m16 - m32).max() / spread:.3f}% of the rewards' range, "
          f"{100 * np.abs(m16 - m32).max() / m32.std():.3f}% of their std; median relative "
          f"error {100 * np.median(rel):.3f}%; Spearman {spearman(m32, m16):.6f}")


if __name__ == "__main__":
    main()
