"""Choosing queries: score a pool's candidate pairs with an acquisition function, take the best.

The expensive part is the reward network, so it runs once per needed state, never per pair:

1. the pool's candidate snippets are taken in blocks (random order, ~``block_rows`` rows each);
2. for a block, the union of its snippets' rows goes through the model once
   (:meth:`RewardModel.state_rewards`: all posterior samples in one batched pass), and the
   snippet returns come from prefix sums (:func:`~oprl_cli.reward.acquisition.snippet_returns`);
3. every candidate pair whose two snippets are now known is scored with array operations.

With ``budget_s`` the search is anytime: after each block it stops when the budget is spent
and returns the best pairs among those scored so far (always at least one block). Pairs already
labelled are never candidates.

Ties. With 7 members the hard-vote disagreement takes only 4 values (0, 6/49, 10/49, 12/49), so
hundreds of candidates can share the top score and the tie-break, not the acquisition, picks
the query. ``tie_break`` (``--tie-break``) says how: ``soft`` ranks tied pairs by the soft
disagreement (the std of the posterior samples' Bradley-Terry probabilities,
:func:`~oprl_cli.reward.acquisition.soft_disagreement`), then at random; ``random`` at random
(seeded; oprl before 2026-12-24); ``first`` by pool order, the lowest pair index (``argmax``
over the candidates, as the paper's code; ``--preset paper``). Every search records how many
scored pairs shared the top score (``top_ties``) and how many the tie-break could not tell
apart (``top_ties_after``): :meth:`SearchResult.summary`.

An acquisition with ``select="kcenter"`` takes its batch by greedy k-centre over snippet
features (:func:`kcenter_select`). Otherwise the batch is chosen greedily from the top without
near-duplicates: a pair is passed over when
one of its snippets shares a row with a snippet already chosen in the batch (for pools made by
``oprl pool``, whose snippets never overlap: when it reuses a chosen snippet). Only when the
candidates run out does a batch repeat snippets.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from oprl_cli.errors import OprlError
from oprl_cli.formats.queries import TIE_BREAKS
from oprl_cli.reward.acquisition import (ACQUISITION_REGISTRY, KCENTER_POOL, get_acquisition,
                                         kcenter_greedy, snippet_returns, soft_disagreement)

BLOCK_ROWS = 1 << 15
#: ``search(mc_masks=...)``: the posterior samples of MC dropout when scoring pairs
MC_MASKS = ("fixed", "per-pair")
#: masks a "per-pair" search draws each pair's from (the paper's code draws fresh ones)
MC_MASK_BANK = 1000


#: ``search(tie_break=...)``'s default, chosen by results/acquisition.md's pre-registered rule:
#: over 18 (maze, seed) runs ensem-dis with soft ties ended 0.019 below random ties in held-out
#: accuracy (6 wins, 12 losses), so random stays
DEFAULT_TIE_BREAK = "random"


def check_tie_break(tie_break: str) -> str:
    """``tie_break`` if it is one of :data:`TIE_BREAKS`, else a one-line OprlError."""
    if tie_break not in TIE_BREAKS:
        raise OprlError(f"--tie-break must be one of {', '.join(TIE_BREAKS)}, got "
                        f"'{tie_break}'")
    return tie_break


def check_mc_masks(mc_masks: str) -> str:
    """``mc_masks`` if it is one of :data:`MC_MASKS`, else a one-line OprlError."""
    if mc_masks not in MC_MASKS:
        raise OprlError(f"--mc-masks must be one of {', '.join(MC_MASKS)}, got '{mc_masks}'")
    return mc_masks


def parse_acquisition(acq: str) -> tuple[str | None, str | None]:
    """``(model kind, measure)`` of an acquisition name; OprlError listing the names."""
    a = get_acquisition(acq)
    return a.posterior, a.measure


def check_model_for(acq: str, model, where: str | None = None) -> None:
    kind = get_acquisition(acq).posterior
    if kind is None or model is None:
        return
    if model.config.kind != kind:
        good = [n for n in ACQUISITION_REGISTRY.names()
                if n in ACQUISITION_REGISTRY.builtin_names()
                and get_acquisition(n).posterior == model.config.kind]
        w = f"{where}: " if where else ""
        raise OprlError(f"{w}{acq} needs a {kind} reward model but this one is "
                        f"{model.config.kind}; use {' or '.join(good)}, or a {kind} model")


@dataclass
class SearchResult:
    """What :func:`search` found: ``idx`` into ``pool.pairs`` best first, their ``scores``."""

    idx: np.ndarray
    scores: np.ndarray
    acquisition: str
    candidates: int  # pairs not yet labelled
    scored: int  # pairs scored before the budget ran out
    seconds: float
    budget_s: float | None
    beta: float | None
    samples: int  # posterior samples
    states: int = 0  # dataset rows that went through the network
    notes: list[str] = field(default_factory=list)
    tie_break: str | None = None  # None: no model scored (random)
    top_score: float | None = None
    top_ties: int | None = None  # scored pairs sharing the top score
    top_ties_after: int | None = None  # of those, pairs the tie-break could not tell apart
    cut_ties: int | None = None  # scored pairs sharing the last chosen query's score

    def summary(self) -> dict:
        return {"candidates": self.candidates, "scored": self.scored,
                "seconds": round(self.seconds, 4), "budget_s": self.budget_s,
                "beta": self.beta, "samples": self.samples, "states": self.states,
                "tie_break": self.tie_break, "top_score": self.top_score,
                "top_ties": self.top_ties, "top_ties_after": self.top_ties_after,
                "cut_ties": self.cut_ties}


def _exclude_mask(exclude, P: int) -> np.ndarray:
    if exclude is None:
        return np.zeros(P, bool)
    if isinstance(exclude, np.ndarray) and exclude.dtype == bool:
        if exclude.shape != (P,):
            raise ValueError(f"exclude mask has shape {exclude.shape}, expected ({P},)")
        return exclude.copy()
    m = np.zeros(P, bool)
    e = np.fromiter((int(i) for i in exclude), np.int64) if not isinstance(exclude, np.ndarray) \
        else exclude.astype(np.int64).reshape(-1)
    e = e[(e >= 0) & (e < P)]
    m[e] = True
    return m


def block_returns(model, ds, starts: np.ndarray, length: int, seed: int,
                  n_masks: int | None = None) -> tuple[np.ndarray, int]:
    """``(S, n)`` posterior-sample returns of snippets starting at ``starts``, and the number
    of rows evaluated: the union of their rows goes through the model once. ``n_masks``: MC
    dropout only, the number of masks (default the model's ``mc_samples``)."""
    rows = np.unique(np.asarray(starts, np.int64)[:, None] + np.arange(length))
    acts = ds.actions[rows] if model.config.use_actions else None
    kw = {} if n_masks is None else {"n_masks": n_masks}
    r = model.state_rewards(ds.observations[rows], acts, seed=seed, **kw)
    return snippet_returns(r, rows, starts, length), int(rows.shape[0])


def pool_returns(model, ds, pool, snippets: np.ndarray | None = None, seed: int = 0,
                 block_rows: int = BLOCK_ROWS) -> np.ndarray:
    """``(S, n)`` posterior-sample returns of the pool's snippets (all when None)."""
    snippets = np.arange(pool.num_snippets) if snippets is None else np.asarray(snippets)
    L = pool.snippet_length
    per = max(1, block_rows // L)
    out = np.empty((model.num_samples, snippets.shape[0]), np.float32)
    for s in range(0, snippets.shape[0], per):
        out[:, s:s + per], _ = block_returns(model, ds, pool.starts[snippets[s:s + per]], L, seed)
    return out


def _intervals_overlap(a0, a1, starts_used, ends_used) -> bool:
    return bool(np.any((starts_used < a1) & (a0 < ends_used))) if starts_used.size else False


def top_distinct(order: np.ndarray, pool, n: int) -> tuple[np.ndarray, bool]:
    """First ``n`` pairs of ``order`` (indices into ``pool.pairs``, best first) such that no
    two chosen pairs share a snippet row. Returns ``(chosen, relaxed)``; ``relaxed`` is True
    when too few such pairs existed and the rest were filled in ``order`` regardless."""
    chosen: list[int] = []
    s0 = np.zeros(0, np.int64)
    s1 = np.zeros(0, np.int64)
    st, ln = pool.starts, pool.lengths
    for i in order:
        if len(chosen) == n:
            break
        a, b = pool.pairs[i]
        if _intervals_overlap(st[a], st[a] + ln[a], s0, s1) or \
                _intervals_overlap(st[b], st[b] + ln[b], s0, s1):
            continue
        chosen.append(int(i))
        s0 = np.concatenate([s0, st[[a, b]]])
        s1 = np.concatenate([s1, st[[a, b]] + ln[[a, b]]])
    relaxed = False
    if len(chosen) < n:
        relaxed = True
        have = set(chosen)
        for i in order:
            if len(chosen) == n:
                break
            if int(i) not in have:
                chosen.append(int(i))
    return np.asarray(chosen, np.int64), relaxed


def snippet_features(dataset, pool, snippets: np.ndarray) -> np.ndarray:
    """``(n, obs_dim)`` mean observation over each snippet's rows (k-centre's features)."""
    snippets = np.asarray(snippets, np.int64)
    out = np.empty((snippets.shape[0], int(np.prod(dataset.observations.shape[1:]))),
                   np.float64)
    for j, i in enumerate(snippets):
        s0, ln = int(pool.starts[i]), int(pool.lengths[i])
        out[j] = np.asarray(dataset.observations[s0:s0 + ln], np.float64).reshape(ln, -1).mean(0)
    return out


def pair_embedding(fa: np.ndarray, fb: np.ndarray) -> np.ndarray:
    """A pair's features, the same whichever snippet is A: ``[(fa + fb) / 2, |fa - fb|]``."""
    return np.concatenate([(fa + fb) / 2.0, np.abs(fa - fb)], axis=1)


def kcenter_select(candidates: np.ndarray, dataset, pool, n: int,
                   labelled: np.ndarray | None = None) -> np.ndarray:
    """``n`` of ``candidates`` (pair indices, best first) by greedy k-centre
    (:func:`~oprl_cli.reward.acquisition.kcenter_greedy`) on :func:`pair_embedding` of their
    snippets' mean observations, standardised per feature over candidates and centres; the
    ``labelled`` pairs are the initial centres (Sener & Savarese 2018's core set; B-Pref)."""
    candidates = np.asarray(candidates, np.int64)
    labelled = np.zeros(0, np.int64) if labelled is None else np.asarray(labelled, np.int64)
    both = np.concatenate([candidates, labelled])
    pr = pool.pairs[both]
    snips, inv = np.unique(pr.reshape(-1), return_inverse=True)
    f = snippet_features(dataset, pool, snips)[inv.reshape(-1, 2)]
    emb = pair_embedding(f[:, 0], f[:, 1])
    emb = (emb - emb.mean(0)) / (emb.std(0) + 1e-8)
    k = len(candidates)
    pick = kcenter_greedy(emb[:k], n, emb[k:] if len(labelled) else None)
    return candidates[pick]


def _tie_stats(scores, secondary, valid, idx, tie_break):
    """``(top_score, top_ties, top_ties_after, cut_ties)`` of a search's valid scores."""
    v = scores[valid]
    if v.size == 0:
        return None, 0, 0, 0
    top = float(v.max())
    at_top = valid & (scores == v.max())
    ties = int(at_top.sum())
    after = ties
    if tie_break == "soft" and secondary is not None and ties > 1:
        sec = secondary[at_top]
        after = int((sec == sec.max()).sum())
    cut = int((v == scores[idx[-1]]).sum()) if len(idx) else 0
    return top, ties, after, cut


def search(model, dataset, pool, acq: str, n: int, exclude=None, seed: int = 0,
           budget_s: float | None = None, beta: float | None = None,
           block_rows: int = BLOCK_ROWS, mc_masks: str = "fixed",
           tie_break: str = DEFAULT_TIE_BREAK) -> SearchResult:
    """Score the pool's unlabelled candidate pairs with ``acq`` and pick the best ``n``.

    ``model``: a :class:`~oprl_cli.reward.model.RewardModel` (None only for ``random``);
    ``exclude``: pair indices (or a boolean mask) never to ask; ``beta``: Bradley-Terry
    temperature for information gain (default: the model's ``config.beta``). ``mc_masks``
    (MC dropout only): ``"fixed"`` -- posterior sample ``s`` is the network under mask ``s``
    for every pair, so each sample is one reward function -- or ``"per-pair"``, the paper's
    code: every pair draws its own ``mc_samples`` masks (from a seeded bank of
    :data:`MC_MASK_BANK`), one mask per sample shared by the pair's two snippets.
    ``tie_break``: how pairs with equal scores are ordered, ``soft``, ``random`` or ``first``
    (see the module's docstring).
    """
    t0 = time.perf_counter()
    check_mc_masks(mc_masks)
    check_tie_break(tie_break)
    acquisition = get_acquisition(acq)
    kind = acquisition.posterior
    if n < 1:
        raise OprlError(f"the number of queries must be at least 1, got {n}")
    if budget_s is not None and budget_s <= 0:
        raise OprlError(f"--budget-s must be positive, got {budget_s}")
    if kind is not None and model is None:
        raise OprlError(f"{acq} needs a reward model (or labels to fit one); use --acq random "
                        "for a first round without labels")
    check_model_for(acq, model)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x5E1]))
    P = pool.num_pairs
    free = ~_exclude_mask(exclude, P)
    n_free = int(free.sum())
    notes: list[str] = []
    if n_free == 0:
        raise OprlError(f"{pool.source or 'the pool'}: all {P} candidate pairs are labelled "
                        "already; make a bigger pool (`oprl pool --pairs`)")
    if n > n_free:
        notes.append(f"only {n_free} unlabelled candidate pairs left: asking {n_free}, not {n}")
        n = n_free
    tie = rng.random(P)  # random tie-breaking (and the whole ranking for `random`)
    if kind is None:
        scores = tie.astype(np.float32)
        scores[~free] = -np.inf
        order = np.lexsort((-tie, -scores))[:n_free]
        idx, relaxed = top_distinct(order, pool, n)
        if relaxed:
            notes.append("not enough pairs without shared snippets; some snippets repeat")
        return SearchResult(idx, scores[idx], acq, n_free, n_free, time.perf_counter() - t0,
                            budget_s, None, 0, 0, notes)
    beta = float(model.config.beta if beta is None else beta)
    # blocks of snippets in random order, only snippets some free pair needs
    need = np.zeros(pool.num_snippets, bool)
    need[pool.pairs[free].reshape(-1)] = True
    snip_order = rng.permutation(np.flatnonzero(need))
    per = max(1, block_rows // pool.snippet_length)
    S = model.num_samples
    per_pair = mc_masks == "per-pair" and model.config.kind == "dropout"
    bank = MC_MASK_BANK if per_pair else None
    if per_pair:  # each pair's masks: drawn for every pair up front, so blocks do not matter
        per = max(1, block_rows * S // MC_MASK_BANK // pool.snippet_length)  # same memory
        mrng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x3A5]))
        pair_masks = mrng.integers(0, bank, (S, P))
    returns = np.zeros((bank or S, pool.num_snippets), np.float32)
    known = np.zeros(pool.num_snippets, bool)
    scores = np.full(P, -np.inf, np.float32)
    # soft disagreement, the secondary key of --tie-break soft (the score itself when it is)
    secondary = np.full(P, -np.inf, np.float32) if tie_break == "soft" else None
    same = acquisition.measure == "soft"
    pending = free.copy()
    states = 0
    pa, pb = pool.pairs[:, 0], pool.pairs[:, 1]
    for s in range(0, snip_order.shape[0], per):
        blk = snip_order[s:s + per]
        returns[:, blk], nrows = block_returns(model, dataset, pool.starts[blk],
                                               pool.snippet_length, seed, bank)
        states += nrows
        known[blk] = True
        ready = np.flatnonzero(pending & known[pa] & known[pb])
        if ready.size and per_pair:
            m = pair_masks[:, ready]
            ra, rb = returns[m, pa[ready]], returns[m, pb[ready]]
            scores[ready] = _score_fn(acquisition)(ra, rb, beta)
            if secondary is not None:
                secondary[ready] = scores[ready] if same else soft_disagreement(ra, rb, beta)
            pending[ready] = False
        elif ready.size:
            scores[ready] = acquisition.score_pairs(returns, pool.pairs[ready], beta)
            if secondary is not None:
                from oprl_cli.reward.acquisition import score_pairs

                secondary[ready] = scores[ready] if same else \
                    score_pairs(returns, pool.pairs[ready], "soft", beta)
            pending[ready] = False
        if budget_s is not None and time.perf_counter() - t0 >= budget_s and \
                s + per < snip_order.shape[0] and (free & ~pending).any():
            notes.append(f"budget of {budget_s:g} s spent: scored {int((free & ~pending).sum())}"
                         f" of {n_free} candidate pairs")
            break
    scored = int((free & ~pending).sum())
    valid = free & ~pending
    order = rank(scores, tie_break, tie, secondary)
    order = order[valid[order]]
    take = min(n, scored)
    if acquisition.select == "kcenter" and take > 0:
        cand, _ = top_distinct(order, pool, min(scored, KCENTER_POOL * take))
        idx = kcenter_select(cand, dataset, pool, take, np.flatnonzero(~free))
        idx = idx[np.argsort(-scores[idx], kind="stable")]  # best first, as always
        relaxed = len(cand) < take
    else:
        idx, relaxed = top_distinct(order, pool, take)
    if relaxed:
        notes.append("not enough high-scoring pairs without shared snippets; some snippets "
                     "repeat")
    top, ties, after, cut = _tie_stats(scores, secondary, valid, idx, tie_break)
    return SearchResult(idx, scores[idx], acq, n_free, scored, time.perf_counter() - t0,
                        budget_s, beta, S, states, notes, tie_break, top, ties, after, cut)


def rank(scores: np.ndarray, tie_break: str, tie: np.ndarray,
         secondary: np.ndarray | None = None) -> np.ndarray:
    """All pair indices, best first: by ``scores``, ties broken by ``tie_break``: ``soft``
    (``secondary`` descending, then the random ``tie`` key), ``random`` (``tie``), ``first``
    (the lower pair index)."""
    check_tie_break(tie_break)
    if tie_break == "first":
        return np.argsort(-scores, kind="stable")
    if tie_break == "soft" and secondary is not None:
        return np.lexsort((-tie, -secondary, -scores))
    return np.lexsort((-tie, -scores))


def _score_fn(acquisition):
    """``score(ret_a, ret_b, beta) -> (P,)`` of an acquisition on ``(S, P)`` sample returns."""
    if acquisition.score is not None:
        def fn(a, b, beta):
            return np.asarray(acquisition.score(a, b, float(beta)), np.float32).reshape(-1)
        return fn
    from oprl_cli.reward.acquisition import disagreement, info_gain

    if acquisition.measure == "dis":
        return lambda a, b, beta: disagreement(a, b)
    return info_gain


def select_queries(model, dataset, pool, acq: str, n: int, exclude=None, seed: int = 0,
                   budget_s: float | None = None, beta: float | None = None,
                   mc_masks: str = "fixed", tie_break: str = DEFAULT_TIE_BREAK
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Indices into ``pool.pairs`` of the ``n`` best queries (best first) and their scores.

    See :func:`search` (which also reports how the search went).
    """
    r = search(model, dataset, pool, acq, n, exclude, seed, budget_s, beta,
               mc_masks=mc_masks, tie_break=tie_break)
    return r.idx, r.scores
