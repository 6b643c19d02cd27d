"""Acquisition functions against hand-computed values; the pool search around them."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from oprl_cli.errors import OprlError
from oprl_cli.reward.acquisition import (binary_entropy, bt_probs, disagreement, info_gain,
                                         score_pairs, snippet_returns, vote_fraction)
from oprl_cli.reward.pool import PoolSpec, pool_for_dataset
from oprl_cli.reward.select import search, select_queries, top_distinct
from reward_helpers import synthetic_dataset

# ---- hand-computed examples ------------------------------------------------------------------


def test_disagreement_hand_example():
    # 3 posterior samples (rows) x 3 pairs (columns)
    ra = np.array([[1.0, 0.0, 2.0], [2.0, 0.0, 2.0], [0.0, 0.0, 5.0]])
    rb = np.array([[0.0, 1.0, 2.0], [0.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    # pair 0: samples vote A, A, B -> p = 2/3 -> 2/9
    # pair 1: all vote B -> p = 0 -> 0
    # pair 2: tie, A, A -> p = (2 + 0.5) / 3 = 5/6 -> 5/36
    np.testing.assert_allclose(vote_fraction(ra, rb), [2 / 3, 0.0, 5 / 6])
    np.testing.assert_allclose(disagreement(ra, rb), [2 / 9, 0.0, 5 / 36], rtol=1e-6)
    # an even split is the maximum 1/4
    assert disagreement(np.array([[1.0], [0.0]]), np.array([[0.0], [1.0]]))[0] == 0.25


def test_bt_probs_hand_example():
    p = bt_probs(np.array([[0.0, math.log(3.0), 1e6, -1e6]]), np.zeros((1, 4)), beta=1.0)
    np.testing.assert_allclose(p[0], [0.5, 0.75, 1.0, 0.0], atol=1e-6)
    # temperature: beta * delta is what matters
    p2 = bt_probs(np.array([[math.log(3.0) / 2]]), np.zeros((1, 1)), beta=2.0)
    np.testing.assert_allclose(p2, [[0.75]], rtol=1e-6)
    assert np.isfinite(bt_probs(np.array([[1e30]]), np.array([[-1e30]]), 10.0)).all()


def test_info_gain_hand_example():
    # two samples: R_A - R_B = +ln 3 and -ln 3 -> p = 3/4 and 1/4, mean 1/2
    ra = np.array([[math.log(3.0)], [0.0]])
    rb = np.array([[0.0], [math.log(3.0)]])
    h_each = -(0.75 * math.log(0.75) + 0.25 * math.log(0.25))
    expect = math.log(2.0) - h_each  # H(1/2) - mean H(3/4), H(1/4) = 0.1308 nats
    np.testing.assert_allclose(info_gain(ra, rb, beta=1.0), [expect], rtol=1e-5)
    assert abs(expect - 0.1308) < 1e-3
    # samples that agree give no information whatever their confidence
    np.testing.assert_allclose(info_gain(np.array([[2.0], [2.0]]), np.zeros((2, 1)), 1.0), [0.0],
                               atol=1e-7)
    # confident samples that disagree: close to log 2
    big = info_gain(np.array([[50.0], [0.0]]), np.array([[0.0], [50.0]]), beta=1.0)
    np.testing.assert_allclose(big, [math.log(2.0)], rtol=1e-6)
    # beta sharpens: the same returns are more informative at beta 10
    assert info_gain(ra, rb, 10.0)[0] > info_gain(ra, rb, 1.0)[0]


def test_binary_entropy_edges():
    np.testing.assert_allclose(binary_entropy([0.0, 1.0, 0.5]), [0.0, 0.0, math.log(2)])


def test_info_gain_matches_naive_formula_on_random_values():
    rng = np.random.default_rng(0)
    ra, rb = rng.normal(size=(7, 500)), rng.normal(size=(7, 500))
    p = 1 / (1 + np.exp(-3.0 * (ra - rb)))
    naive = binary_entropy(p.mean(0)) - binary_entropy(p).mean(0)
    np.testing.assert_allclose(info_gain(ra, rb, 3.0), naive, atol=1e-6)
    assert (info_gain(ra, rb, 3.0) >= 0).all()


def test_score_pairs_equals_direct_and_chunks():
    rng = np.random.default_rng(1)
    ret = rng.normal(size=(5, 40)).astype(np.float32)
    pairs = rng.integers(0, 40, size=(300, 2))
    d = score_pairs(ret, pairs, "dis", chunk=7)
    np.testing.assert_allclose(d, disagreement(ret[:, pairs[:, 0]], ret[:, pairs[:, 1]]))
    g = score_pairs(ret, pairs, "info", beta=2.0, chunk=64)
    np.testing.assert_allclose(g, info_gain(ret[:, pairs[:, 0]], ret[:, pairs[:, 1]], 2.0),
                               rtol=1e-5, atol=1e-7)


def test_snippet_returns_by_prefix_sums_with_overlap():
    rng = np.random.default_rng(2)
    starts = np.array([3, 10, 12, 40])  # 10 and 12 overlap
    L = 5
    rows = np.unique(starts[:, None] + np.arange(L))
    r = rng.normal(size=(3, rows.shape[0]))
    full = np.zeros((3, 60))
    full[:, rows] = r
    expect = np.stack([full[:, s:s + L].sum(1) for s in starts], axis=1)
    np.testing.assert_allclose(snippet_returns(r, rows, starts, L), expect, rtol=1e-5)


# ---- search over a pool with a stand-in model ---------------------------------------------------

class LinearPosterior:
    """A stand-in reward model: sample s rewards a state by w_s . obs; counts rows evaluated."""

    def __init__(self, obs_dim, samples=7, kind="ensemble", seed=0, beta=1.0):
        self.W = np.random.default_rng(seed).normal(size=(samples, obs_dim))
        self.config = SimpleNamespace(kind=kind, use_actions=False, beta=beta)
        self.num_samples = samples
        self.rows_seen = 0
        self.calls = 0

    def state_rewards(self, obs, acts=None, seed=0):
        self.rows_seen += obs.shape[0]
        self.calls += 1
        return (self.W @ obs.T).astype(np.float32)


@pytest.fixture(scope="module")
def small():
    ds = synthetic_dataset(n_episodes=30, mean_len=200, seed=3)
    pool = pool_for_dataset(ds, PoolSpec(snippets=60, pairs=600, heldout=50, seed=0), "mem",
                            "0" * 64)
    return ds, pool


def brute_returns(model, ds, pool):
    r = model.W @ ds.observations.T
    return np.stack([r[:, s:s + pool.snippet_length].sum(1) for s in pool.starts], axis=1)


def test_search_scores_each_state_once_and_matches_brute_force(small):
    ds, pool = small
    m = LinearPosterior(ds.obs_dim)
    res = search(m, ds, pool, "ensem-info", 5, seed=0, beta=1.0)
    # only candidate snippets are evaluated, each row once
    n_cand = int((~pool.heldout_snippet).sum())
    assert m.rows_seen == n_cand * pool.snippet_length == res.states
    ret = brute_returns(m, ds, pool)
    brute = info_gain(ret[:, pool.pairs[:, 0]], ret[:, pool.pairs[:, 1]], 1.0)
    assert res.idx[0] == int(np.argmax(brute))
    np.testing.assert_allclose(res.scores, brute[res.idx], rtol=1e-4)
    assert (np.diff(res.scores) <= 1e-7).all()  # best first
    assert res.scored == res.candidates == pool.num_pairs


def test_search_excludes_labelled_and_batches_distinct_snippets(small):
    ds, pool = small
    m = LinearPosterior(ds.obs_dim)
    first = search(m, ds, pool, "ensem-dis", 10, seed=1)
    again = search(m, ds, pool, "ensem-dis", 10, exclude=first.idx, seed=1)
    assert not set(first.idx) & set(again.idx)
    for res in (first, again):
        snips = pool.pairs[res.idx].reshape(-1)
        assert len(set(snips.tolist())) == snips.shape[0]  # no snippet twice in a batch
    mask = np.ones(pool.num_pairs, bool)
    mask[7] = False
    only = search(m, ds, pool, "ensem-dis", 3, exclude=mask, seed=0)
    assert only.idx.tolist() == [7] and only.notes


def test_search_all_labelled_is_an_error(small):
    ds, pool = small
    with pytest.raises(OprlError, match="labelled already"):
        search(None, ds, pool, "random", 1, exclude=np.ones(pool.num_pairs, bool))


def test_random_is_seeded_and_model_free(small):
    ds, pool = small
    a = select_queries(None, ds, pool, "random", 8, seed=5)
    b = select_queries(None, ds, pool, "random", 8, seed=5)
    c = select_queries(None, ds, pool, "random", 8, seed=6)
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.array_equal(a[0], c[0])
    with pytest.raises(OprlError, match="needs a reward model"):
        search(None, ds, pool, "ensem-dis", 1)
    with pytest.raises(OprlError):
        search(None, ds, pool, "random", 0)


def test_acquisition_needs_matching_model_kind(small):
    ds, pool = small
    with pytest.raises(OprlError, match="needs a dropout"):
        search(LinearPosterior(ds.obs_dim, kind="ensemble"), ds, pool, "drop-dis", 1)
    res = search(LinearPosterior(ds.obs_dim, samples=30, kind="dropout"), ds, pool,
                 "drop-dis", 2)
    assert res.samples == 30 and len(res.idx) == 2


def test_budget_makes_search_anytime(small):
    ds, pool = small

    class Slow(LinearPosterior):
        def state_rewards(self, obs, acts=None, seed=0):
            import time

            time.sleep(0.05)
            return super().state_rewards(obs, acts, seed)

    m = Slow(ds.obs_dim)
    res = search(m, ds, pool, "ensem-dis", 3, seed=0, budget_s=0.01, block_rows=500)
    assert 0 < res.scored < res.candidates
    assert len(res.idx) == 3 and any("budget" in n for n in res.notes)
    full = search(LinearPosterior(ds.obs_dim), ds, pool, "ensem-dis", 3, block_rows=500)
    assert full.scored == full.candidates


def test_top_distinct_relaxes_only_when_needed(small):
    _, pool = small
    # all pairs that contain snippet pool.pairs[0, 0]
    s = pool.pairs[0, 0]
    share = np.flatnonzero((pool.pairs == s).any(1))
    chosen, relaxed = top_distinct(share, pool, 2)
    assert relaxed and len(chosen) == 2
    chosen, relaxed = top_distinct(np.arange(pool.num_pairs), pool, 5)
    assert not relaxed and len(set(pool.pairs[chosen].ravel().tolist())) == 10


def _dropout_model(obs_dim, samples=30, seed=0):
    from oprl_cli.reward.model import RewardConfig, RewardModel, init_layers

    cfg = RewardConfig(kind="dropout", hidden=(16, 8), mc_samples=samples, normalize=False)
    return RewardModel(cfg, obs_dim, 1, init_layers(obs_dim, cfg.hidden, 1, [seed]))


def test_per_pair_mc_masks_score_each_pair_with_its_own_masks(small):
    """--mc-masks per-pair (the paper's): pair p's sample s is the network under mask
    pair_masks[s, p] of a seeded bank, for both snippets of the pair; fixed masks use mask s
    for every pair. Checked against the returns of every bank mask computed directly."""
    from oprl_cli.reward.select import MC_MASK_BANK

    ds, pool = small
    m = _dropout_model(ds.obs_dim)
    n = 5
    fixed = search(m, ds, pool, "drop-dis", n, seed=4)
    per = search(m, ds, pool, "drop-dis", n, seed=4, mc_masks="per-pair")
    again = search(m, ds, pool, "drop-dis", n, seed=4, mc_masks="per-pair")
    np.testing.assert_array_equal(per.idx, again.idx)
    np.testing.assert_array_equal(per.scores, again.scores)
    # the brute-force per-pair scores of every candidate pair
    bank = m.state_rewards(ds.observations, seed=4, n_masks=MC_MASK_BANK)  # (K, T)
    assert np.allclose(bank[:30], m.state_rewards(ds.observations, seed=4), atol=1e-5)
    L = pool.snippet_length
    c = np.concatenate([np.zeros((bank.shape[0], 1)), np.cumsum(bank, 1, dtype=np.float64)], 1)
    ret = (c[:, pool.starts + L] - c[:, pool.starts]).astype(np.float32)  # (K, snippets)
    mrng = np.random.default_rng(np.random.SeedSequence([4, 0x3A5]))
    pm = mrng.integers(0, MC_MASK_BANK, (30, pool.num_pairs))
    a, b = pool.pairs[:, 0], pool.pairs[:, 1]
    brute = disagreement(ret[pm, a], ret[pm, b])
    np.testing.assert_allclose(per.scores, brute[per.idx], atol=1e-6)
    assert per.scores[0] == pytest.approx(brute.max(), abs=1e-6)
    # fixed masks score with the first 30 bank masks for every pair: another score
    brute_fixed = disagreement(ret[:30, a], ret[:30, b])
    np.testing.assert_allclose(fixed.scores, brute_fixed[fixed.idx], atol=1e-6)
    assert not np.allclose(brute, brute_fixed)
    # information gain goes the same way; an ensemble ignores the option
    info = search(m, ds, pool, "drop-info", 3, seed=4, mc_masks="per-pair")
    np.testing.assert_allclose(info.scores, info_gain(ret[pm, a], ret[pm, b], 1.0)[info.idx],
                               rtol=1e-4, atol=1e-6)
    lin = LinearPosterior(ds.obs_dim)
    e1 = search(lin, ds, pool, "ensem-dis", 3, seed=1)
    e2 = search(lin, ds, pool, "ensem-dis", 3, seed=1, mc_masks="per-pair")
    np.testing.assert_array_equal(e1.idx, e2.idx)
    with pytest.raises(OprlError, match="--mc-masks"):
        search(m, ds, pool, "drop-dis", 1, mc_masks="fresh")


# ---- acquisitions beyond the paper, tie-breaks (issue 28) ----------------------------------------

def test_soft_disagreement_and_entropy_hand_example():
    from oprl_cli.reward.acquisition import predictive_entropy, soft_disagreement

    # 2 samples, 2 pairs: sample returns differ by +1 / -1 (pair 0) and +1 / +1 (pair 1)
    ra = np.array([[1.0, 1.0], [0.0, 1.0]])
    rb = np.array([[0.0, 0.0], [1.0, 0.0]])
    s = 1 / (1 + math.exp(-1))  # sigmoid(1)
    np.testing.assert_allclose(soft_disagreement(ra, rb, 1.0), [s - 0.5, 0.0], atol=1e-6)
    np.testing.assert_allclose(predictive_entropy(ra, rb, 1.0),
                               [math.log(2), -(s * math.log(s) + (1 - s) * math.log(1 - s))],
                               atol=1e-6)
    # beta scales the logits
    np.testing.assert_allclose(soft_disagreement(ra, rb, 2.0)[0],
                               1 / (1 + math.exp(-2)) - 0.5, atol=1e-6)


def test_fused_soft_and_entropy_match_direct():
    from oprl_cli.reward.acquisition import predictive_entropy, score_pairs, soft_disagreement

    rng = np.random.default_rng(5)
    ret = rng.normal(size=(7, 40)).astype(np.float32) * 3
    pairs = rng.integers(0, 40, (300, 2))
    a, b = ret[:, pairs[:, 0]], ret[:, pairs[:, 1]]
    np.testing.assert_allclose(score_pairs(ret, pairs, "soft", 0.7, chunk=64),
                               soft_disagreement(a, b, 0.7), atol=1e-6)
    np.testing.assert_allclose(score_pairs(ret, pairs, "ent", 0.7, chunk=64),
                               predictive_entropy(a, b, 0.7), atol=1e-6)


def test_new_acquisitions_are_registered_with_their_sources():
    from oprl_cli.reward.acquisition import get_acquisition, predictive_entropy, \
        soft_disagreement, kcenter_greedy

    for name, kind in [("ensem-soft", "ensemble"), ("ensem-ent", "ensemble"),
                       ("ensem-kcenter", "ensemble"), ("drop-soft", "dropout"),
                       ("drop-ent", "dropout"), ("drop-kcenter", "dropout")]:
        a = get_acquisition(name)
        assert a.posterior == kind
        assert (a.select == "kcenter") == name.endswith("kcenter")
    assert "Lee" in soft_disagreement.__doc__ and "B-Pref" in soft_disagreement.__doc__
    assert "Gal" in predictive_entropy.__doc__
    assert "Sener" in kcenter_greedy.__doc__


def test_kcenter_greedy_hand_example():
    from oprl_cli.reward.acquisition import kcenter_greedy

    f = np.array([[0.0], [0.1], [5.0], [10.0], [10.1]])
    # no centres: row 0 first, then the farthest (10.1), then the farthest from both (5)
    assert kcenter_greedy(f, 3).tolist() == [0, 4, 2]
    # a labelled centre at 10: the first pick is the farthest from it (row 0)
    assert kcenter_greedy(f, 2, np.array([[10.0]])).tolist() == [0, 2]
    assert kcenter_greedy(f, 9).shape == (5,)


def m_soft_all(m, ds, pool):
    from oprl_cli.reward.acquisition import soft_disagreement

    ret = brute_returns(m, ds, pool)
    return soft_disagreement(ret[:, pool.pairs[:, 0]], ret[:, pool.pairs[:, 1]], 1.0)


def test_kcenter_batch_is_more_spread_than_top_k(small):
    from oprl_cli.reward.select import pair_embedding, snippet_features

    ds, pool = small
    m = LinearPosterior(ds.obs_dim, seed=2)
    top = search(m, ds, pool, "ensem-soft", 6, seed=0)
    kc = search(m, ds, pool, "ensem-kcenter", 6, seed=0)
    again = search(m, ds, pool, "ensem-kcenter", 6, seed=0)
    assert kc.idx.tolist() == again.idx.tolist() and len(set(kc.idx.tolist())) == 6
    # scored by soft disagreement, chosen among the 10 x 6 best, reported best first
    assert (np.diff(kc.scores) <= 1e-7).all()
    order = np.argsort(-m_soft_all(m, ds, pool), kind="stable")
    cand, _ = top_distinct(order, pool, 60)
    assert set(kc.idx.tolist()) <= set(cand.tolist())
    assert kc.idx.tolist() != top.idx.tolist()
    snips = pool.pairs[kc.idx].reshape(-1)
    assert len(set(snips.tolist())) == snips.shape[0]

    def spread(idx):
        pr = pool.pairs[idx]
        f = snippet_features(ds, pool, pr.reshape(-1)).reshape(len(idx), 2, -1)
        e = pair_embedding(f[:, 0], f[:, 1])
        d = ((e[:, None] - e[None]) ** 2).sum(-1)
        return d[np.triu_indices(len(idx), 1)].min()

    assert spread(kc.idx) > spread(top.idx)


def test_tie_break_soft_orders_ties_by_soft_disagreement(small):
    from oprl_cli.reward.acquisition import soft_disagreement

    ds, pool = small
    m = LinearPosterior(ds.obs_dim, seed=7)
    res = {tb: search(m, ds, pool, "ensem-dis", 1, seed=3, tie_break=tb)
           for tb in ("soft", "random", "first")}
    ret = brute_returns(m, ds, pool)
    dis = disagreement(ret[:, pool.pairs[:, 0]], ret[:, pool.pairs[:, 1]])
    soft = soft_disagreement(ret[:, pool.pairs[:, 0]], ret[:, pool.pairs[:, 1]], 1.0)
    top = dis.max()
    tied = np.flatnonzero(np.isclose(dis, top))
    assert len(tied) > 1  # the hard vote ties here
    for r in res.values():
        assert r.top_ties == len(tied) and math.isclose(r.top_score, float(top), rel_tol=1e-6)
        assert r.idx[0] in tied
    assert res["soft"].idx[0] == tied[np.argmax(soft[tied])]
    assert res["soft"].top_ties_after == 1
    assert res["first"].idx[0] == tied.min()
    assert res["random"].top_ties_after == len(tied)
    s = res["soft"].summary()
    assert s["tie_break"] == "soft" and s["top_ties"] == len(tied) and s["top_ties_after"] == 1
    with pytest.raises(OprlError, match="--tie-break must be one of soft, random, first"):
        search(m, ds, pool, "ensem-dis", 1, tie_break="best")


def test_random_acquisition_records_no_ties(small):
    ds, pool = small
    r = search(None, ds, pool, "random", 3, seed=0)
    assert r.summary()["top_ties"] is None and r.summary()["tie_break"] is None
