"""Agreement between annotators and merging their answers: pure functions on arrays.

Several rows of a labels file (or of several files) may answer the same pair, each under its
``annotator``. Here a *pair* is the unordered question ``(min(a, b), max(a, b), length)``: an
answer given with A and B the other way round is flipped (A <-> B) into the pair's canonical
orientation, the one of its first row. A *rating* is an answer A, B or equal (categories 0, 1,
2); a skipped answer (-1) is no rating and takes part in no agreement statistic. When one
annotator answered a pair more than once, their last row counts.

* :func:`vote_table`: the (pairs x annotators) table of ratings, ``MISSING`` where an annotator
  did not rate a pair;
* :func:`percent_agreement`, :func:`cohen_kappa`: two annotators on the pairs both rated;
  Cohen's kappa ``(p_o - p_e) / (1 - p_e)`` with ``p_e`` from the two annotators' own
  marginals (Cohen 1960); undefined (NaN) when ``p_e = 1`` (both always gave one and the same
  answer) or when no pair is shared;
* :func:`fleiss_kappa`: a (subjects x categories) count table (Fleiss 1971); subjects may have
  different numbers of raters (at least 2 each): ``P_i = (sum_j n_ij^2 - n_i) / (n_i (n_i -
  1))``, ``P_bar`` their mean, ``p_j = sum_i n_ij / sum_i n_i``, ``P_e = sum_j p_j^2``,
  kappa ``(P_bar - P_e) / (1 - P_e)``; with a constant number of raters this is Fleiss' own;
* :func:`merge_votes`: one answer per pair by a rule (majority, soft, one annotator).

Nothing here reads files or needs statsmodels; the glue at the end (:func:`agreement_report`
for `oprl info`, :func:`merge_labels` for `oprl labels merge`) turns a
:class:`~oprl_cli.formats.labels.Labels` into these arrays and back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LABEL_A, LABEL_B, LABEL_EQUAL, LABEL_SKIP = 0, 1, 2, -1
LABEL_NOT_GOLD = -2
MISSING = -9
CATEGORIES = (LABEL_A, LABEL_B, LABEL_EQUAL)
RULES = ("majority", "soft", "annotator=NAME")


# ---- pairs, orientation, the vote table ---------------------------------------------------------

def pair_keys(start_a, start_b, length) -> tuple[np.ndarray, np.ndarray]:
    """``(keys (N, 3) int64, swapped (N,) bool)``: each row's unordered pair and whether its A is
    the pair's larger start (``swapped``: its A/B answer is flipped into the canonical order)."""
    a = np.asarray(start_a, np.int64).reshape(-1)
    b = np.asarray(start_b, np.int64).reshape(-1)
    ln = np.broadcast_to(np.asarray(length, np.int64), a.shape)
    keys = np.stack([np.minimum(a, b), np.maximum(a, b), ln], axis=1)
    return keys, a > b


def flip(label: np.ndarray, swapped: np.ndarray) -> np.ndarray:
    """A <-> B where ``swapped`` (equal and skip unchanged)."""
    lab = np.asarray(label, np.int64).copy()
    s = np.asarray(swapped, bool)
    a, b = s & (lab == LABEL_A), s & (lab == LABEL_B)
    lab[a], lab[b] = LABEL_B, LABEL_A
    return lab


@dataclass
class VoteTable:
    """``votes[p, k]``: annotator ``k``'s rating of pair ``p`` in the pair's canonical order
    (0 A, 1 B, 2 equal, -1 skipped, ``MISSING``); ``rows[p, k]``: the row it came from (-1)."""

    keys: np.ndarray  # (P, 3) canonical (start_min, start_max, length)
    first_row: np.ndarray  # (P,) the pair's first row (its orientation is the canonical one)
    annotators: list
    votes: np.ndarray  # (P, K) int64
    rows: np.ndarray  # (P, K) int64

    def ratings(self) -> np.ndarray:
        """``votes`` with skips as ``MISSING`` (only A, B, equal are ratings)."""
        v = self.votes.copy()
        v[v == LABEL_SKIP] = MISSING
        return v

    def counts(self) -> np.ndarray:
        """``(P, 3)`` number of A, B and equal ratings per pair."""
        v = self.ratings()
        return np.stack([(v == c).sum(1) for c in CATEGORIES], axis=1)


def vote_table(start_a, start_b, length, label, annotator, order=None) -> VoteTable:
    """The (pairs x annotators) table of ``label`` rows (see the module doc). ``order``: the
    rows' order in time (default: as given); a later row of the same annotator on the same
    pair replaces the earlier one. Pairs are listed in order of first appearance, annotators in
    order of first appearance."""
    keys, swapped = pair_keys(start_a, start_b, length)
    lab = np.asarray(label, np.int64).reshape(-1)
    ann = [str(x) for x in annotator]
    n = keys.shape[0]
    if not (lab.shape[0] == n == len(ann)):
        raise ValueError("start_a, start_b, label and annotator must have one entry per row")
    seq = np.arange(n) if order is None else np.asarray(order, np.int64)
    if n == 0:
        return VoteTable(np.zeros((0, 3), np.int64), np.zeros(0, np.int64), [],
                         np.zeros((0, 0), np.int64), np.zeros((0, 0), np.int64))
    uniq, first, inv = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    by_first = np.argsort(first, kind="stable")  # pairs in order of first appearance
    rank = np.empty_like(by_first)
    rank[by_first] = np.arange(by_first.size)
    pidx = rank[inv]
    # orientation of each pair: that of its first row
    canon_swapped = swapped[first[by_first]]
    lab = flip(lab, swapped != canon_swapped[pidx])
    names = list(dict.fromkeys(ann))
    where = {a: k for k, a in enumerate(names)}
    kidx = np.array([where[a] for a in ann], np.int64)
    P, K = uniq.shape[0], len(names)
    votes = np.full((P, K), MISSING, np.int64)
    rows = np.full((P, K), -1, np.int64)
    for i in np.argsort(seq, kind="stable"):  # later rows overwrite earlier ones
        votes[pidx[i], kidx[i]] = lab[i]
        rows[pidx[i], kidx[i]] = i
    return VoteTable(uniq[by_first], first[by_first], names, votes, rows)


# ---- agreement statistics -----------------------------------------------------------------------

def _shared(x, y) -> np.ndarray:
    x, y = np.asarray(x, np.int64), np.asarray(y, np.int64)
    return np.isin(x, CATEGORIES) & np.isin(y, CATEGORIES)


def percent_agreement(x, y) -> tuple[float, int]:
    """``(fraction of shared ratings that are equal, number shared)``; NaN when none shared."""
    m = _shared(x, y)
    n = int(m.sum())
    if n == 0:
        return math.nan, 0
    return float(np.mean(np.asarray(x)[m] == np.asarray(y)[m])), n


def cohen_kappa(x, y, categories=CATEGORIES) -> float:
    """Cohen's kappa of two raters over the items both rated (see the module doc)."""
    m = _shared(x, y)
    if not m.any():
        return math.nan
    x, y = np.asarray(x, np.int64)[m], np.asarray(y, np.int64)[m]
    po = float(np.mean(x == y))
    pe = float(sum(np.mean(x == c) * np.mean(y == c) for c in categories))
    if 1.0 - pe < 1e-12:
        return math.nan
    return (po - pe) / (1.0 - pe)


def fleiss_kappa(counts) -> float:
    """Fleiss' kappa of a ``(subjects, categories)`` table of rating counts (see the module
    doc); subjects with fewer than 2 ratings are left out; NaN when none is left or when every
    rating is one category."""
    t = np.asarray(counts, np.float64)
    if t.ndim != 2:
        raise ValueError("counts must be a (subjects, categories) table")
    n = t.sum(1)
    t, n = t[n >= 2], n[n >= 2]
    if t.shape[0] == 0:
        return math.nan
    P_i = ((t ** 2).sum(1) - n) / (n * (n - 1))
    p_j = t.sum(0) / n.sum()
    Pe = float((p_j ** 2).sum())
    if 1.0 - Pe < 1e-12:
        return math.nan
    return (float(P_i.mean()) - Pe) / (1.0 - Pe)


def accuracy_against(label, truth) -> tuple[float, int]:
    """``(fraction of rows whose rating equals truth, rows compared)`` over rows where both are
    ratings (A, B or equal); NaN when none."""
    return percent_agreement(label, truth)


# ---- merging ------------------------------------------------------------------------------------

def majority(counts) -> np.ndarray:
    """One label per pair from ``(P, 3)`` A/B/equal counts: A when it has more votes than B, B
    when B has more, equal otherwise (a tie between A and B, or only equal votes); -1 (no
    answer) where a pair has no rating at all. An equal vote counts for neither side."""
    c = np.asarray(counts, np.int64)
    out = np.where(c[:, 0] > c[:, 1], LABEL_A, np.where(c[:, 1] > c[:, 0], LABEL_B, LABEL_EQUAL))
    out[c.sum(1) == 0] = LABEL_SKIP
    return out.astype(np.int64)


def parse_rule(rule: str) -> tuple[str, str | None]:
    """``majority`` | ``soft`` | ``annotator=NAME`` -> (kind, name); ValueError otherwise."""
    r = (rule or "").strip()
    if r in ("majority", "soft"):
        return r, None
    if r.startswith("annotator="):
        name = r.split("=", 1)[1].strip()
        if name:
            return "annotator", name
    raise ValueError(f"unknown --rule {rule!r}; use majority, soft or annotator=NAME")


def gold_accuracy(table: VoteTable, gold_of_row: np.ndarray, label_of_row: np.ndarray) -> dict:
    """Per annotator ``(accuracy, n)`` on the rows that carry a gold answer (``gold != -2``):
    the row's rating compared with its gold answer (both in the row's own orientation)."""
    g = np.asarray(gold_of_row, np.int64)
    lab = np.asarray(label_of_row, np.int64)
    out = {}
    for k, name in enumerate(table.annotators):
        rows = table.rows[:, k]
        rows = rows[rows >= 0]
        rows = rows[g[rows] != LABEL_NOT_GOLD]
        out[name] = accuracy_against(lab[rows], g[rows])
    return out


# ---- glue on Labels -----------------------------------------------------------------------------

def _none_if_nan(x: float):
    return None if x is None or not math.isfinite(x) else float(x)


def table_of(lab) -> VoteTable:
    """The vote table of a :class:`~oprl_cli.formats.labels.Labels` (rows in time order)."""
    ann = getattr(lab, "annotator", None) or list(lab.teacher)
    order = np.argsort(np.nan_to_num(np.asarray(lab.time, np.float64), nan=-np.inf),
                       kind="stable")
    seq = np.empty(len(lab), np.int64)
    seq[order] = np.arange(len(lab))
    return vote_table(lab.start_a, lab.start_b, lab.length, lab.label, ann, order=seq)


def rational_answers(ds, lab) -> np.ndarray | None:
    """The simulated rational teacher's answer to every row (B-Pref's beta = inf, mistake 0,
    the dataset's own rewards; :mod:`oprl_cli.reward.teachers`), in the row's orientation;
    None when the dataset has no rewards."""
    from oprl_cli.reward.teachers import TeacherConfig, teach

    r = getattr(ds, "rewards", None)
    if r is None or len(r) == 0 or not np.isfinite(np.asarray(r, np.float64)).all():
        return None
    if len(lab) == 0:
        return np.zeros(0, np.int64)
    return teach(ds, TeacherConfig(), lab.start_a, lab.start_b, lab.length, seed=0) \
        .astype(np.int64)


def agreement_report(lab, ds=None) -> dict:
    """Per annotator: answers, ratings, skips, agreement with gold answers and (``ds`` with
    rewards) with the rational teacher; per pair of annotators: shared pairs, percent
    agreement, Cohen's kappa; Fleiss' kappa over the pairs rated by more than 2 annotators.
    Fractions in [0, 1]; an undefined statistic is None (valid JSON)."""
    t = table_of(lab)
    label = np.asarray(lab.label, np.int64)
    gold = np.asarray(getattr(lab, "gold", np.full(len(lab), LABEL_NOT_GOLD)), np.int64)
    truth = rational_answers(ds, lab) if ds is not None else None
    ratings = t.ratings()
    per = []
    gacc = gold_accuracy(t, gold, label)
    for k, name in enumerate(t.annotators):
        rows = t.rows[:, k]
        rows = rows[rows >= 0]
        g, gn = gacc[name]
        e = {"name": name, "pairs": int(rows.size),
             "ratings": int(np.isin(label[rows], CATEGORIES).sum()),
             "skipped": int((label[rows] == LABEL_SKIP).sum()),
             "gold": {"agreement": _none_if_nan(g), "pairs": gn}}
        if truth is not None:
            a, n = accuracy_against(label[rows], truth[rows])
            e["rational_teacher"] = {"agreement": _none_if_nan(a), "pairs": n}
        per.append(e)
    pairwise = []
    K = len(t.annotators)
    for i in range(K):
        for j in range(i + 1, K):
            pa, n = percent_agreement(ratings[:, i], ratings[:, j])
            if n == 0:
                continue
            pairwise.append({"a": t.annotators[i], "b": t.annotators[j], "shared": n,
                             "agreement": _none_if_nan(pa),
                             "cohen_kappa": _none_if_nan(cohen_kappa(ratings[:, i],
                                                                     ratings[:, j]))})
    counts = t.counts()
    raters = counts.sum(1)
    multi = raters > 2
    out = {"annotators": per, "pairwise": pairwise,
           "pairs": int(t.keys.shape[0]),
           "pairs_by_raters": {str(int(r)): int((raters == r).sum())
                               for r in np.unique(raters)},
           "fleiss_kappa": {"kappa": _none_if_nan(fleiss_kappa(counts[multi])) if multi.any()
                            else None, "pairs": int(multi.sum()),
                            "raters": sorted({int(r) for r in raters[multi]})}}
    if truth is None and ds is not None:
        out["rational_teacher"] = "the dataset has no rewards"
    return out


@dataclass
class MergeResult:
    labels: object  # Labels
    rule: str
    kept: list  # annotators whose answers were used
    left_out: dict  # annotator -> why
    pairs: int
    rows_in: int


def merge_labels(inputs: list, rule: str = "majority", min_gold_accuracy: float | None = None,
                 sources: list | None = None) -> MergeResult:
    """One labels set from several (see :func:`majority` for ties and ``formats/labels.md``).

    ``inputs``: Labels of one dataset. ``majority``: one row per pair, in the orientation of
    the pair's first row, labelled by :func:`majority` of the annotators' last ratings (a pair
    with only skips is left out); ``soft``: every annotator's last answer on every pair kept as
    its own row, so fit-reward's cross-entropy over a pair's rows is that over the fraction of
    its votes (A 1, B 0, equal 0.5); ``annotator=NAME``: that annotator's last answers.
    ``min_gold_accuracy``: annotators whose agreement with the gold answers is below it are
    left out first (an annotator with no gold answer is kept). ValueError for bad input."""
    from oprl_cli.formats.labels import Labels, concat_labels

    kind, name = parse_rule(rule)
    srcs = list(sources or [getattr(x, "source", "") or f"input {i + 1}"
                            for i, x in enumerate(inputs)])
    if not inputs:
        raise ValueError("no labels to merge")
    first = inputs[0]
    for x, s in zip(inputs[1:], srcs[1:]):
        if x.dataset_sha256 != first.dataset_sha256:
            raise ValueError(f"{s}: labels for another dataset ({x.dataset}, SHA-256 "
                             f"{x.dataset_sha256[:12]}...) than {srcs[0]} ({first.dataset}, "
                             f"{first.dataset_sha256[:12]}...); merge labels of one dataset")
    pools = {x.pool_sha256 for x in inputs if len(x)}
    lab = inputs[0]
    for x in inputs[1:]:
        lab = concat_labels(lab, x) if len(x) else lab
    if len(lab) == 0:
        raise ValueError(f"{', '.join(map(str, srcs))}: no answers to merge")
    t = table_of(lab)
    label = np.asarray(lab.label, np.int64)
    gold = np.asarray(lab.gold, np.int64)
    left_out = {}
    keep = np.ones(len(t.annotators), bool)
    if min_gold_accuracy is not None:
        for k, (nm, (acc, n)) in enumerate(gold_accuracy(t, gold, label).items()):
            if n and acc < min_gold_accuracy:
                keep[k] = False
                left_out[nm] = f"gold agreement {acc:.3f} on {n} pairs < {min_gold_accuracy:g}"
    if kind == "annotator":
        if name not in t.annotators:
            raise ValueError(f"no answers by annotator {name!r}; the files hold "
                             f"{', '.join(t.annotators)}")
        k = t.annotators.index(name)
        if not keep[k]:
            raise ValueError(f"annotator {name!r} is left out by --min-gold-accuracy "
                             f"({left_out[name]})")
        for j, nm in enumerate(t.annotators):
            if j != k and keep[j]:
                left_out[nm] = "not the annotator asked for"
        keep[:] = False
        keep[k] = True
    if not keep.any():
        raise ValueError("every annotator is left out by --min-gold-accuracy; lower it")
    kept = [nm for nm, k in zip(t.annotators, keep) if k]
    pool = pools.pop() if len(pools) == 1 else None
    if kind in ("soft", "annotator"):
        rows = t.rows[:, keep]
        rows = np.sort(rows[rows >= 0])
        out = _take(lab, rows)
        if pool is None:
            out.pair_index = np.full(len(out), -1, np.int64)
        out.pool_sha256 = pool
        return MergeResult(out, rule, kept, left_out, int(t.keys.shape[0]), len(lab))
    sub = VoteTable(t.keys, t.first_row, kept, t.votes[:, keep], t.rows[:, keep])
    counts = sub.counts()
    maj = majority(counts)
    ok = maj != LABEL_SKIP
    fr = t.first_row[ok]
    times = np.asarray(lab.time, np.float64)
    when = np.array([np.nanmax(times[r[r >= 0]]) if (r >= 0).any() else np.nan
                     for r in sub.rows[ok]])
    teacher = [f"merge:majority A={a} B={b} equal={e}" for a, b, e in counts[ok]]
    _, swapped = pair_keys(lab.start_a[fr], lab.start_b[fr], lab.length[fr])
    g = np.full(fr.size, LABEL_NOT_GOLD, np.int64)
    for i, r in enumerate(sub.rows[ok]):  # a gold-check pair keeps its gold answer
        for j in r[r >= 0]:
            if gold[j] != LABEL_NOT_GOLD:
                _, sw = pair_keys(lab.start_a[j:j + 1], lab.start_b[j:j + 1], lab.length[j])
                g[i] = flip(gold[j:j + 1], sw != swapped[i:i + 1])[0]
    out = Labels(lab.dataset, lab.dataset_sha256, pool, lab.start_a[fr], lab.start_b[fr],
                 lab.length[fr], lab.pair_index[fr] if pool is not None else
                 np.full(fr.size, -1, np.int64), maj[ok].astype(np.int8), teacher, when,
                 annotator=["majority"] * int(fr.size), watch_s=np.full(fr.size, np.nan),
                 gold=g.astype(np.int8))
    return MergeResult(out, rule, kept, left_out, int(t.keys.shape[0]), len(lab))


def _take(lab, rows):
    from oprl_cli.formats.labels import take_labels

    return take_labels(lab, rows)
