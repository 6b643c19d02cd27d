"""Agreement between annotators and merging (oprl_cli.reward.agreement): the kappas against
textbook values and statsmodels, the vote table's orientation and last-answer rules, and the
merge rules (majority ties, soft, one annotator, gold filtering)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from oprl_cli.formats.labels import LABEL_NOT_GOLD, Labels
from oprl_cli.reward.agreement import (LABEL_A, LABEL_B, LABEL_EQUAL, LABEL_SKIP, MISSING,
                                       agreement_report, cohen_kappa, fleiss_kappa, majority,
                                       merge_labels, parse_rule, percent_agreement, vote_table)

# Fleiss (1971) as worked on Wikipedia's "Fleiss' kappa" page: 10 subjects, 14 raters, 5
# categories; P_bar = 0.378, P_e = 0.213, kappa = 0.210
FLEISS_WIKI = np.array([[0, 0, 0, 0, 14], [0, 2, 6, 4, 2], [0, 0, 3, 5, 6], [0, 3, 9, 2, 0],
                        [2, 2, 8, 1, 1], [7, 7, 0, 0, 0], [3, 2, 6, 3, 0], [2, 5, 3, 2, 2],
                        [6, 5, 2, 1, 0], [0, 2, 2, 3, 7]])


def _raters(table):
    """Two raters' label vectors from a 2x2 contingency table [[yy, yn], [ny, nn]]."""
    x, y = [], []
    for i in range(2):
        for j in range(2):
            x += [i] * table[i][j]
            y += [j] * table[i][j]
    return np.array(x), np.array(y)


def test_cohen_kappa_textbook_values():
    # Wikipedia's "Cohen's kappa" examples: po 0.7, pe 0.5 -> 0.4; po 0.6, pe 0.54 -> 0.1304
    x, y = _raters([[20, 5], [10, 15]])
    assert cohen_kappa(x, y) == pytest.approx(0.4)
    assert percent_agreement(x, y) == (pytest.approx(0.7), 50)
    x, y = _raters([[45, 15], [25, 15]])
    assert cohen_kappa(x, y) == pytest.approx((0.6 - 0.54) / 0.46)
    # by hand, three categories: 6 items, agree on 4; marginals x (2, 2, 2), y (3, 2, 1)
    x = np.array([0, 0, 1, 1, 2, 2])
    y = np.array([0, 0, 1, 1, 0, 1])
    po, pe = 4 / 6, (2 * 3 + 2 * 2 + 2 * 1) / 36
    assert cohen_kappa(x, y) == pytest.approx((po - pe) / (1 - pe))
    # perfect agreement 1, systematic disagreement < 0, a constant pair undefined
    assert cohen_kappa([0, 1, 0, 1], [0, 1, 0, 1]) == pytest.approx(1.0)
    assert cohen_kappa([0, 1, 0, 1], [1, 0, 1, 0]) == pytest.approx(-1.0)
    assert math.isnan(cohen_kappa([0, 0, 0], [0, 0, 0]))
    # skips and missing ratings are not shared items
    assert percent_agreement([0, LABEL_SKIP, MISSING, 1], [0, 0, 1, 0]) == (0.5, 2)
    assert math.isnan(cohen_kappa([MISSING], [0]))


def test_fleiss_kappa_textbook_and_statsmodels():
    assert fleiss_kappa(FLEISS_WIKI) == pytest.approx(0.2099, abs=5e-4)
    sm = pytest.importorskip("statsmodels.stats.inter_rater")
    rng = np.random.default_rng(0)
    for _ in range(5):
        t = rng.multinomial(5, [0.5, 0.3, 0.2], size=30)
        assert fleiss_kappa(t) == pytest.approx(sm.fleiss_kappa(t, method="fleiss"))
    assert fleiss_kappa(FLEISS_WIKI) == pytest.approx(sm.fleiss_kappa(FLEISS_WIKI))
    # complete agreement 1; one category everywhere undefined; < 2 raters left out
    assert fleiss_kappa([[3, 0, 0], [0, 3, 0]]) == pytest.approx(1.0)
    assert math.isnan(fleiss_kappa([[3, 0, 0], [3, 0, 0]]))
    assert fleiss_kappa([[3, 0, 0], [0, 3, 0], [1, 0, 0]]) == pytest.approx(1.0)
    # varying raters per subject: P_i per subject, p_j over all ratings (by hand)
    t = np.array([[2, 1, 0], [0, 4, 0]])
    P = np.array([(4 + 1 - 3) / 6, (16 - 4) / 12])
    p = np.array([2, 5, 0]) / 7
    assert fleiss_kappa(t) == pytest.approx((P.mean() - (p ** 2).sum()) / (1 - (p ** 2).sum()))


def test_vote_table_orients_pairs_and_keeps_the_last_answer():
    # rows: alice on (10, 50) A; bob on the same pair shown as (50, 10) answering A (= B in the
    # canonical order); alice again on (10, 50), later: B; carol skips; bob on another pair
    t = vote_table([10, 50, 10, 10, 7], [50, 10, 50, 50, 90], 5, [0, 0, 1, -1, 2],
                   ["alice", "bob", "alice", "carol", "bob"], order=[0, 1, 2, 3, 4])
    assert t.annotators == ["alice", "bob", "carol"]
    assert t.keys.tolist() == [[10, 50, 5], [7, 90, 5]]
    assert t.votes.tolist() == [[LABEL_B, LABEL_B, LABEL_SKIP], [MISSING, LABEL_EQUAL, MISSING]]
    assert t.rows.tolist() == [[2, 1, 3], [-1, 4, -1]]
    assert t.counts().tolist() == [[0, 2, 0], [0, 0, 1]]
    # an earlier time puts row 2 before row 0: alice's last answer is then A
    t = vote_table([10, 50, 10], [50, 10, 50], 5, [0, 0, 1], ["alice", "bob", "alice"],
                   order=[2, 1, 0])
    assert t.votes[0].tolist() == [LABEL_A, LABEL_B]


def test_majority_rule_and_ties():
    c = np.array([[2, 1, 0], [1, 2, 0], [1, 1, 0], [1, 1, 1], [0, 0, 2], [0, 0, 0], [1, 0, 2]])
    assert majority(c).tolist() == [LABEL_A, LABEL_B, LABEL_EQUAL, LABEL_EQUAL, LABEL_EQUAL,
                                    LABEL_SKIP, LABEL_A]
    assert parse_rule("annotator=bob") == ("annotator", "bob")
    for bad in ("", "mean", "annotator="):
        with pytest.raises(ValueError):
            parse_rule(bad)


def labels(sa, sb, lab, ann, gold=None, sha="d" * 64, pool="p" * 64, t0=1000.0):
    n = len(sa)
    return Labels("ds.h5", sha, pool, sa, sb, [5] * n, list(range(n)), lab,
                  [f"oracle:{a}" for a in ann], t0 + np.arange(n), annotator=ann,
                  gold=gold if gold is not None else [LABEL_NOT_GOLD] * n)


def test_merge_majority_soft_annotator_and_gold_filter():
    # three pairs; alice right on gold, carol wrong on gold
    a = labels([0, 20, 40], [10, 30, 50], [0, 1, 0], ["alice"] * 3, gold=[0, -2, -2])
    b = labels([10, 20, 40], [0, 30, 50], [1, 1, 1], ["bob"] * 3, t0=2000.0)  # pair 0 swapped
    c = labels([0, 20, 40], [10, 30, 50], [1, 0, 1], ["carol"] * 3, gold=[0, -2, -2], t0=3000.)
    m = merge_labels([a, b, c], "majority")
    assert m.labels.label.tolist() == [LABEL_A, LABEL_B, LABEL_B]
    assert m.labels.start_a.tolist() == [0, 20, 40] and m.labels.gold.tolist() == [0, -2, -2]
    assert m.labels.annotator == ["majority"] * 3 and m.kept == ["alice", "bob", "carol"]
    assert m.labels.teacher[0] == "merge:majority A=2 B=1 equal=0"
    # carol's gold agreement is 0: left out; the tie on pair 2 (alice A, bob B) is equal
    m = merge_labels([a, b, c], "majority", min_gold_accuracy=0.5)
    assert m.kept == ["alice", "bob"] and "carol" in m.left_out
    assert m.labels.label.tolist() == [LABEL_A, LABEL_B, LABEL_EQUAL]
    s = merge_labels([a, b, c], "soft")
    assert len(s.labels) == 9 and sorted(s.labels.annotator) == ["alice"] * 3 + ["bob"] * 3 + \
        ["carol"] * 3
    one = merge_labels([a, b, c], "annotator=bob")
    assert one.labels.annotator == ["bob"] * 3 and one.labels.label.tolist() == [1, 1, 1]
    with pytest.raises(ValueError, match="no answers by annotator 'dave'"):
        merge_labels([a, b], "annotator=dave")
    with pytest.raises(ValueError, match="another dataset"):
        merge_labels([a, labels([0], [10], [0], ["x"], sha="e" * 64)], "majority")
    with pytest.raises(ValueError, match="no answers"):
        merge_labels([Labels.empty("ds.h5", "d" * 64)], "majority")
    with pytest.raises(ValueError, match="every annotator"):
        merge_labels([c], "majority", min_gold_accuracy=0.9)


def test_agreement_report_is_json_safe_and_counts():
    import json

    a = labels([0, 20, 40], [10, 30, 50], [0, 1, 0], ["alice"] * 3, gold=[0, -2, -2])
    b = labels([0, 20, 40], [10, 30, 50], [0, 1, -1], ["bob"] * 3)
    c = labels([0, 20], [10, 30], [0, 0], ["carol"] * 2)
    from oprl_cli.formats.labels import concat_labels

    r = agreement_report(concat_labels(concat_labels(a, b), c))
    json.dumps(r, allow_nan=False)  # no NaN anywhere
    by = {e["name"]: e for e in r["annotators"]}
    assert by["alice"]["pairs"] == 3 and by["bob"]["skipped"] == 1
    assert by["alice"]["gold"] == {"agreement": 1.0, "pairs": 1}
    assert by["bob"]["gold"] == {"agreement": None, "pairs": 0}
    pw = {(p["a"], p["b"]): p for p in r["pairwise"]}
    assert pw[("alice", "bob")]["shared"] == 2 and pw[("alice", "bob")]["agreement"] == 1.0
    assert pw[("alice", "carol")]["agreement"] == 0.5
    assert r["fleiss_kappa"]["pairs"] == 2 and r["fleiss_kappa"]["raters"] == [3]
    assert r["pairs_by_raters"] == {"1": 1, "3": 2}  # bob skipped pair 3
