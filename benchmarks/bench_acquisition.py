"""Acquisition speed: pairs scored per second, the reward forward pass, one full active round.

Prints, measured in this one run (timings drift between runs; compare within a run):

1. candidate pairs scored per second from per-sample snippet returns (disagreement and
   information gain; 7 ensemble members and 30 dropout samples); goal >= 1,000,000/s;
2. the batched forward pass of the reward model (all members at once) in states x members per
   second, against a plain float32 matmul of the same machine: the matmul's FLOP rate divided
   by the MLP's FLOPs per state is the rate a perfect pass would reach;
3. one full active round on a dataset (default maze2d-umaze, 1M steps): refit (warm start,
   1 epoch, 15 labels) + rescore every candidate pair of a pool (default 1,000 snippets of 50
   steps, 10,000 pairs) + pick the query, with 7 members; goal <= 1 s on 2 cores.

    nice -n 10 python benchmarks/bench_acquisition.py --dataset /work/data/maze2d-umaze
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from oprl_cli import runtime  # noqa: E402

runtime.configure()  # the process settings `oprl` chooses, before torch is imported

from oprl_cli.reward.acquisition import score_pairs, snippet_returns  # noqa: E402


def best_of(fn, repeat=5):
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts), float(np.median(ts))


def bench_scoring(n_pairs: int, n_snippets: int = 1000) -> None:
    rng = np.random.default_rng(0)
    pairs = rng.integers(0, n_snippets, size=(n_pairs, 2))
    print(f"1. scoring {n_pairs:,} candidate pairs among {n_snippets:,} snippets "
          "(given per-sample snippet returns)")
    for samples in (7, 30):
        ret = rng.normal(size=(samples, n_snippets)).astype(np.float32)
        for measure in ("dis", "info"):
            best, med = best_of(lambda: score_pairs(ret, pairs, measure, beta=1.0))
            print(f"   {samples:2d} samples, {measure:4s}: {n_pairs / best:13,.0f} pairs/s "
                  f"(best of 5; median {n_pairs / med:,.0f})")
    # prefix sums from per-state rewards to snippet returns
    L = 50
    starts = np.sort(rng.choice(n_snippets * 2, n_snippets, replace=False)) * L
    rows = np.unique(starts[:, None] + np.arange(L))
    r = rng.normal(size=(7, rows.shape[0])).astype(np.float32)
    best, _ = best_of(lambda: snippet_returns(r, rows, starts, L))
    print(f"   snippet returns by prefix sums: {rows.shape[0] * 7 / best:,.0f} states x members/s"
          f" ({best * 1e3:.1f} ms for {n_snippets} snippets x 7)")


def bench_forward(obs: np.ndarray, members: int = 7, repeat: int = 5) -> None:
    import torch

    from oprl_cli.reward.model import RewardConfig, RewardModel, configure_threads

    threads = configure_threads()
    cfg = RewardConfig(members=members)
    m = RewardModel.create(cfg, obs.shape[1], 0, seed=0)
    m.state_rewards(obs[:4096])
    sizes = [obs.shape[1], *cfg.hidden, 1]
    flops = 2 * sum(a * b for a, b in zip(sizes[:-1], sizes[1:]))  # per state and member
    # the reference: the network's dominant layer shape (2048x512 @ 512x256), repeated until
    # it does as many FLOPs as the forward pass; interleaved with it, so both see the same load
    a = torch.randn(2048, 512)
    b = torch.randn(512, 256)
    n_mm = max(1, round(obs.shape[0] * members * flops / (2 * 2048 * 512 * 256)))

    def matmuls():
        with torch.inference_mode():
            for _ in range(n_mm):
                torch.mm(a, b)

    fw, mm = [], []
    for _ in range(repeat):
        t = time.perf_counter()
        m.state_rewards(obs)
        fw.append(time.perf_counter() - t)
        t = time.perf_counter()
        matmuls()
        mm.append(time.perf_counter() - t)
    rate = obs.shape[0] * members / min(fw)
    ideal = obs.shape[0] * members / min(mm)
    print(f"2. forward pass, {members} members, {obs.shape[0]:,} states, {threads} threads: "
          f"{rate:,.0f} states x members/s ({min(fw):.3f} s best, {np.median(fw):.3f} s median "
          f"of {repeat})")
    print(f"   plain float32 matmul of the same FLOPs (2048x512 @ 512x256 x {n_mm}), "
          f"interleaved: {min(mm):.3f} s best = {ideal:,.0f} states x members/s "
          f"({obs.shape[0] * members * flops / min(mm) / 1e9:.1f} GFLOP/s): the pass runs at "
          f"{rate / ideal:.0%} of the matmul rate (medians: {np.median(mm) / np.median(fw):.0%})")


def bench_round(dataset: str, snippets: int, pairs: int, members: int = 7,
                labels: int = 15) -> None:
    from oprl_cli.formats.dataset import dataset_sha256, read_dataset
    from oprl_cli.formats.labels import Labels
    from oprl_cli.reward.fit import fit_reward
    from oprl_cli.reward.model import RewardConfig
    from oprl_cli.reward.pool import PoolSpec, labelled_pairs, pool_for_dataset
    from oprl_cli.reward.select import search
    from oprl_cli.reward.teachers import TeacherConfig, teach

    t = time.perf_counter()
    ds = read_dataset(dataset)
    t_read = time.perf_counter() - t
    pool = pool_for_dataset(ds, PoolSpec(snippets=snippets, pairs=pairs, heldout=0), dataset,
                            dataset_sha256(dataset))
    n_c = int((~pool.heldout_snippet).sum())
    idx = np.arange(labels)
    sa, sb, ln = pool.pair_rows(idx)
    lab = Labels(dataset, pool.dataset_sha256, None, sa, sb, ln, idx,
                 teach(ds, TeacherConfig(), sa, sb, ln, 0), ["oracle"] * labels,
                 np.zeros(labels))
    cfg = RewardConfig(members=members, batch_size=1)
    model, _ = fit_reward(ds, lab, cfg, seed=0)
    exclude = labelled_pairs(pool, lab)
    one = RewardConfig(members=members, batch_size=1, epochs=1)
    fit_reward(ds, lab, one, seed=1, init=model)  # warm-up
    times = []
    for k in range(3):
        t0 = time.perf_counter()
        m2, _ = fit_reward(ds, lab, one, seed=k, init=model)
        t1 = time.perf_counter()
        res = search(m2, ds, pool, "ensem-dis", 1, exclude, seed=k)
        t2 = time.perf_counter()
        times.append((t2 - t0, t1 - t0, t2 - t1, res.states))
    tot, fit_s, score_s, states = min(times)
    print(f"3. one active round on {dataset} ({len(ds):,} steps, read in {t_read:.1f} s): pool "
          f"of {n_c} snippets x {pool.snippet_length} steps, {pool.num_pairs:,} pairs, "
          f"{members} members, {labels} labels")
    print(f"   refit (1 epoch, warm) {fit_s:.3f} s + rescore {states:,} states and "
          f"{res.candidates:,} pairs {score_s:.3f} s = {tot:.3f} s (best of 3; all: "
          + ", ".join(f"{x[0]:.2f}" for x in times) + ")")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", default="/work/data/maze2d-umaze")
    ap.add_argument("--pairs", type=int, default=1_000_000, help="pairs for the scoring rate")
    ap.add_argument("--pool-snippets", type=int, default=1000)
    ap.add_argument("--pool-pairs", type=int, default=10_000)
    ap.add_argument("--skip-round", action="store_true")
    a = ap.parse_args()
    bench_scoring(a.pairs)
    rng = np.random.default_rng(0)
    bench_forward(rng.normal(size=(a.pool_snippets * 50, 4)).astype(np.float32))
    if not a.skip_round:
        bench_round(a.dataset, a.pool_snippets, a.pool_pairs)


if __name__ == "__main__":
    main()
