"""The multi-annotator labelling core (oprl_cli.interactive.hub) without HTTP: who is given
what (K = 1 never shares a pair, K = 2 at most two at once and never twice to one person),
undo, resume from the file, gold pairs, and the refusals the API turns into 404 / 409."""

from __future__ import annotations

import numpy as np
import pytest

from oprl_cli.formats.common import Provenance
from oprl_cli.formats.labels import LABEL_A, LABEL_B, LABEL_NOT_GOLD, Labels, read_labels
from oprl_cli.interactive.hub import Hub, HubError, StaticPicker
from oprl_cli.interactive.session import LabelStore, Pair

SHA = "cd" * 32


def _hub(tmp_path, n=6, K=1, gold=None, rate=0.0, name="l.h5"):
    pairs = [Pair(10 * i, 500 + 10 * i, 10, i) for i in range(n)]
    store = LabelStore(tmp_path / name, "d.h5", SHA, None, Provenance())
    return Hub(store, StaticPicker(pairs), per_pair=K, gold=gold, gold_rate=rate, seed=0)


def test_k1_never_gives_one_pair_to_two_annotators(tmp_path):
    hub = _hub(tmp_path, n=3)
    a, b, c = (hub.current(x) for x in ("alice", "bob", "carol"))
    assert len({a.id, b.id, c.id}) == 3
    assert hub.current("dave") is None  # every pair is being answered
    assert hub.current("alice").id == a.id  # asking again: the same pair
    hub.answer("alice", a.id, LABEL_A, 1.0)
    assert hub.current("alice") is None  # nothing left for her now
    hub.release("bob")  # bob leaves: his pair goes to the next who asks
    assert hub.current("dave").id == b.id
    hub.answer("dave", b.id, LABEL_B)
    hub.answer("carol", c.id, LABEL_A)
    assert hub.done
    lab = read_labels(tmp_path / "l.h5")
    assert lab.annotator == ["alice", "dave", "carol"]
    assert lab.watch_s[0] == 1.0 and np.isfinite(lab.watch_s).all()


def test_k2_at_most_two_at_once_never_twice_to_one(tmp_path):
    hub = _hub(tmp_path, n=4, K=2)
    names = ["a", "b", "c", "d", "e"]
    rng = np.random.default_rng(0)
    answered: dict = {}
    for _ in range(200):
        who = names[rng.integers(len(names))]
        it = hub.current(who)
        holders = {}
        for n, x in hub.assigned.items():
            holders.setdefault(x.id, []).append(n)
        assert all(len(v) <= 2 for v in holders.values())
        if it is None:
            if hub.done:
                break
            continue
        if rng.random() < 0.3:
            hub.release(who)
            continue
        assert who not in answered.get(it.id, set())
        hub.answer(who, it.id, int(rng.integers(0, 3)))
        answered.setdefault(it.id, set()).add(who)
    assert hub.done
    assert all(len(v) == 2 for v in answered.values()) and len(answered) == 4
    assert hub.progress()["done"] == 8 and hub.progress()["total"] == 8


def test_refusals_undo_and_resume(tmp_path):
    hub = _hub(tmp_path, n=3)
    it = hub.current("alice")
    with pytest.raises(HubError) as e:
        hub.answer("alice", "q99", LABEL_A)
    assert e.value.status == 404
    with pytest.raises(HubError) as e:
        hub.answer("bob", it.id, LABEL_A)  # not bob's pair
    assert e.value.status == 409
    with pytest.raises(HubError) as e:
        hub.undo("alice")
    assert e.value.status == 409  # nothing to undo
    hub.answer("alice", it.id, LABEL_A)
    with pytest.raises(HubError) as e:
        hub.answer("alice", it.id, LABEL_B)
    assert e.value.status == 409
    nxt = hub.current("alice")
    u = hub.undo("alice")
    assert u["pair"] == it.id and hub.current("alice").id == it.id
    assert len(read_labels(tmp_path / "l.h5")) == 0
    assert hub.current("bob").id == nxt.id  # the pair she had went back
    hub.answer("alice", it.id, LABEL_B)
    # a new hub on the same file (a restart): her answer counts, the rest is asked
    hub2 = _hub(tmp_path, n=3)
    assert hub2.progress()["done"] == 1
    got = {hub2.current("x").id, hub2.current("y").id}
    assert it.id not in got and len(got) == 2


def test_gold_pairs_are_mixed_in_and_recorded(tmp_path):
    gold = Labels("d.h5", SHA, None, [7000, 7100, 7200], [8000, 8100, 8200], [10] * 3,
                  [-1] * 3, [LABEL_A, LABEL_B, 2], ["oracle:gt"] * 3, [0.0] * 3)
    hub = _hub(tmp_path, n=20, gold=gold, rate=0.4)
    for _ in range(30):
        it = hub.current("alice")
        if it is None:
            break
        hub.answer("alice", it.id, LABEL_A)
    lab = read_labels(tmp_path / "l.h5")
    g = lab.gold != LABEL_NOT_GOLD
    assert 1 <= g.sum() <= 3  # each gold pair at most once per annotator
    assert set(lab.gold[g].tolist()) <= {0, 1, 2}
    for i in np.flatnonzero(g):
        j = [7000, 7100, 7200].index(int(lab.start_a[i]))
        assert lab.gold[i] == [LABEL_A, LABEL_B, 2][j]
    assert (~g).sum() == 20  # every session pair, gold pairs not counted in the progress
    assert hub.done and hub.progress()["done"] == 20
    with pytest.raises(Exception):
        _hub(tmp_path, gold=None, rate=0.2, name="x.h5")


def test_a_pair_held_too_long_goes_back(tmp_path):
    t = [1000.0]
    pairs = [Pair(10 * i, 500 + 10 * i, 10, i) for i in range(1)]
    store = LabelStore(tmp_path / "l.h5", "d.h5", SHA, None, Provenance())
    hub = Hub(store, StaticPicker(pairs), clock=lambda: t[0], hold_s=60)
    it = hub.current("alice")
    assert hub.current("bob") is None  # alice has it
    t[0] += 61  # alice left
    assert hub.current("bob").id == it.id
    with pytest.raises(HubError) as e:
        hub.answer("alice", it.id, LABEL_A)
    assert e.value.status == 409
    hub.answer("bob", it.id, LABEL_B)
    assert hub.done and read_labels(tmp_path / "l.h5").annotator == ["bob"]
