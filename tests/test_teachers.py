"""Simulated teachers (B-Pref knobs), the `labels` file kind, and `oprl label --oracle`."""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest

from oprl_cli.errors import FormatError, OprlError
from oprl_cli.formats.common import Provenance
from oprl_cli.formats.labels import (LABEL_A, LABEL_B, LABEL_EQUAL, LABEL_SKIP, Labels,
                                     append_labels, read_labels, write_labels)
from oprl_cli.reward.teachers import TeacherConfig, answer, snippet_sums, teach
from reward_helpers import synthetic_dataset, write_synthetic


def _answer(cfg, ra, rb, da=None, db=None, seed=0):
    ra, rb = np.asarray(ra, float), np.asarray(rb, float)
    return answer(cfg, ra, rb, ra if da is None else np.asarray(da, float),
                  rb if db is None else np.asarray(db, float), np.random.default_rng(seed))


def test_rational_teacher_is_exact():
    lab = _answer(TeacherConfig(), [3.0, 1.0, 2.0, -1.0], [1.0, 3.0, 2.0, -1.5])
    assert lab.tolist() == [LABEL_A, LABEL_B, LABEL_EQUAL, LABEL_A]


def test_mistake_one_flips_every_preference():
    rng = np.random.default_rng(0)
    ra, rb = rng.normal(size=200), rng.normal(size=200)
    exact = _answer(TeacherConfig(), ra, rb)
    flipped = _answer(TeacherConfig(mistake=1.0), ra, rb)
    assert (flipped == 1 - exact).all()
    some = _answer(TeacherConfig(mistake=0.3), ra, rb, seed=1)
    assert 0.2 < (some != exact).mean() < 0.4


def test_skip_and_equal_thresholds():
    cfg = TeacherConfig(skip_below=1.0, equal_within=0.5)
    ra = [0.5, 0.9, 3.0, 3.0, 0.2]
    rb = [0.2, 5.0, 3.4, 2.0, 0.9]
    # both below 1 -> skip; one above -> answered; |3.0-3.4| < 0.5 -> equal; else rational
    assert _answer(cfg, ra, rb).tolist() == [LABEL_SKIP, LABEL_B, LABEL_EQUAL, LABEL_A,
                                             LABEL_SKIP]
    # equal overrides a mistake, as in B-Pref
    assert _answer(TeacherConfig(equal_within=1.0, mistake=1.0), [1.0], [1.5]).tolist() == \
        [LABEL_EQUAL]


def test_gamma_weights_late_steps_more():
    r = np.zeros(20)
    r[0:3] = 1.0  # snippet A (rows 0..9): good at the start, return 3
    r[18:20] = 1.0  # snippet B (rows 10..19): good at the end, return 2
    np.testing.assert_allclose(snippet_sums(r, [0, 10], 10), [3.0, 2.0])
    g = 0.5
    np.testing.assert_allclose(snippet_sums(r, [0], 10, g), [g ** 9 + g ** 8 + g ** 7])
    np.testing.assert_allclose(snippet_sums(r, [10], 10, g), [g + 1.0])
    ds = synthetic_dataset(n_episodes=4, mean_len=30)
    rew = np.zeros(len(ds))
    rew[:20] = r
    ds = ds.with_rewards(rew, {})
    assert teach(ds, TeacherConfig(), [0], [10], 10, 0).tolist() == [LABEL_A]
    assert teach(ds, TeacherConfig(gamma=g), [0], [10], 10, 0).tolist() == [LABEL_B]


def test_boltzmann_teacher_follows_bradley_terry():
    n = 4000
    d = np.full(n, math.log(3.0))  # P(A) = 3/4 at beta = 1
    lab = _answer(TeacherConfig(beta=1.0), d, np.zeros(n))
    assert set(np.unique(lab).tolist()) <= {LABEL_A, LABEL_B}
    assert abs((lab == LABEL_A).mean() - 0.75) < 0.03
    sharp = _answer(TeacherConfig(beta=100.0), d, np.zeros(n))
    assert (sharp == LABEL_A).mean() > 0.999
    # same seed, same answers
    np.testing.assert_array_equal(lab, _answer(TeacherConfig(beta=1.0), d, np.zeros(n)))


def test_teacher_config_validation():
    for bad in (dict(beta=0.0), dict(gamma=0.0), dict(gamma=1.5), dict(mistake=-0.1),
                dict(mistake=2.0), dict(equal_within=-1.0), dict(skip_below=math.inf)):
        with pytest.raises(OprlError):
            TeacherConfig(**bad).validate()
    assert TeacherConfig().describe() == ("oracle:gt beta=inf gamma=1 mistake=0 "
                                          "skip_below=none equal_within=none")


def test_teach_on_dataset_matches_ground_truth_returns():
    ds = synthetic_dataset(n_episodes=10, mean_len=200)
    rng = np.random.default_rng(0)
    sa, sb = rng.integers(0, 1500, 50), rng.integers(0, 1500, 50)
    lab = teach(ds, TeacherConfig(), sa, sb, 50, seed=0)
    c = np.concatenate([[0], np.cumsum(ds.rewards.astype(np.float64))])
    truth = np.where(c[sa + 50] - c[sa] > c[sb + 50] - c[sb], LABEL_A, LABEL_B)
    np.testing.assert_array_equal(lab, truth)
    # the maze-dense task reward on this dataset is its ground truth
    task = teach(ds, TeacherConfig(reward="maze-dense"), sa, sb, 50, seed=0)
    np.testing.assert_array_equal(task, truth)
    with pytest.raises(OprlError, match="outside the dataset"):
        teach(ds, TeacherConfig(), [len(ds) - 10], [0], 50, 0)


# ---- labels file kind ---------------------------------------------------------------------------

def _labels(n, sha="a" * 64, pool="b" * 64, off=0):
    return Labels("d.h5", sha, pool, np.arange(n) + off, np.arange(n) + 100 + off,
                  np.full(n, 50), np.arange(n), np.resize([0, 1, 2, -1], n).astype(np.int8),
                  [f"oracle:gt #{i}" for i in range(n)], np.arange(n) + 1e9)


def test_labels_round_trip_and_append(tmp_path):
    p = tmp_path / "l.h5"
    write_labels(_labels(3), p, Provenance.make([], seed=1))
    back = read_labels(p)
    assert len(back) == 3 and back.teacher[2] == "oracle:gt #2"
    np.testing.assert_array_equal(back.label, [0, 1, 2])
    assert back.pool_sha256 == "b" * 64 and back.time[0] == 1e9
    append_labels(p, _labels(2, off=10), Provenance.make([], seed=2))
    both = read_labels(p)
    assert len(both) == 5 and both.start_a.tolist() == [0, 1, 2, 10, 11]
    assert [h["added"] for h in both.history] == [3, 2]
    # another pool: pair indices become ambiguous and are dropped
    append_labels(p, _labels(1, pool="c" * 64, off=20), Provenance.make([]))
    mixed = read_labels(p)
    assert mixed.pool_sha256 is None and (mixed.pair_index == -1).all()
    # another dataset: refused, file untouched
    with pytest.raises(FormatError, match="another dataset"):
        append_labels(p, _labels(1, sha="e" * 64), Provenance.make([]))
    assert len(read_labels(p)) == 6
    # empty files are valid
    write_labels(Labels.empty("d.h5", "a" * 64), tmp_path / "e.h5", Provenance.make([]))
    assert len(read_labels(tmp_path / "e.h5")) == 0


def test_labels_file_rejections(tmp_path):
    p = tmp_path / "l.h5"
    write_labels(_labels(3), p, Provenance.make([]))
    bad = tmp_path / "bad.h5"
    bad.write_bytes(p.read_bytes())
    with h5py.File(bad, "a") as h5:
        h5["label"][0] = 7
    with pytest.raises(FormatError, match="unknown label"):
        read_labels(bad)
    miss = tmp_path / "miss.h5"
    miss.write_bytes(p.read_bytes())
    with h5py.File(miss, "a") as h5:
        del h5["teacher"]
    with pytest.raises(FormatError, match="missing dataset 'teacher'"):
        read_labels(miss)
    with pytest.raises(FormatError, match="not a 'labels' file"):
        read_labels(write_synthetic(tmp_path / "d.h5", n_episodes=3, mean_len=60))


# ---- oprl label --oracle ------------------------------------------------------------------------

@pytest.fixture
def queries(cli, tmp_path):
    d = write_synthetic(tmp_path / "data.h5", n_episodes=30, mean_len=200)
    r = cli("pool", d, "--snippets", "60", "--pairs", "500", "--heldout", "50")
    r = cli("query", r.out.strip(), "--acq", "random", "-n", "6", "--seed", "1")
    assert r.code == 0, r.err
    return r.out.strip(), d


def test_label_oracle_appends(cli, tmp_path, queries):
    q, d = queries
    out = tmp_path / "labels.h5"
    r = cli("label", "--oracle", q, "-o", out)
    assert r.code == 0, r.err
    assert r.out.strip() == str(out)
    lab = read_labels(out)
    assert len(lab) == 6 and all(t.startswith("oracle:gt beta=inf") for t in lab.teacher)
    ds = synthetic_dataset(n_episodes=30, mean_len=200)
    np.testing.assert_array_equal(lab.label, teach(ds, TeacherConfig(), lab.start_a,
                                                   lab.start_b, 50, 0))
    # the same queries again: nothing new is asked
    r = cli("label", "--oracle", q, "-o", out)
    assert r.code == 0 and "already" in r.err and len(read_labels(out)) == 6
    # new queries append to the existing file
    r = cli("query", q.replace("queries", "pool"), "--acq", "random", "-n", "3", "--labels", out,
            "--seed", "2", "-o", tmp_path / "q2.h5")
    assert r.code == 0, r.err
    r = cli("label", "--oracle", tmp_path / "q2.h5", "-o", out, "--mistake", "1", "--seed", "3")
    assert r.code == 0, r.err
    lab = read_labels(out)
    assert len(lab) == 9 and "mistake=1" in lab.teacher[-1]
    # stdin input and a derived output name beside the queries
    r = cli("label", "--oracle", input=f"{q}\n")
    assert r.code == 0 and r.out.strip().endswith(".labels.h5")


def test_label_bad_input(cli, tmp_path, queries):
    q, d = queries
    cases = [
        (("label", q), "--oracle"),
        (("label", "--oracle", q, "--task", "no-such-task"), "no-such-task"),
        (("label", "--oracle", q, "--mistake", "2"), "--mistake"),
        (("label", "--oracle", d), "not a 'queries' file"),
    ]
    other = write_synthetic(tmp_path / "other.h5", n_episodes=30, mean_len=200, seed=9)
    r = cli("pool", other, "--snippets", "40", "--pairs", "100", "--heldout", "20")
    r = cli("query", r.out.strip(), "--acq", "random", "-n", "2")
    r = cli("label", "--oracle", r.out.strip(), "-o", tmp_path / "other-labels.h5")
    assert r.code == 0
    cases.append((("label", "--oracle", q, "-o", tmp_path / "other-labels.h5"),
                  "another dataset"))
    for args, what in cases:
        r = cli(*args)
        assert r.code == 2, (args, r.err)
        assert len(r.err.strip().splitlines()) == 1 and what in r.err, r.err


def test_teach_snippet_bounds_are_exact():
    """A snippet ending on the dataset's last row is answered; one row further is refused."""
    ds = synthetic_dataset(n_episodes=3, mean_len=60)
    T = len(ds)
    lab = teach(ds, TeacherConfig(), [T - 10], [0], 10, seed=0)
    c = ds.rewards.astype(np.float64)
    assert lab[0] == (LABEL_A if c[T - 10:].sum() > c[:10].sum() else LABEL_B)
    for sa, sb in (([T - 9], [0]), ([0], [T - 9]), ([-1], [0])):
        with pytest.raises(OprlError, match="outside the dataset"):
            teach(ds, TeacherConfig(), sa, sb, 10, seed=0)
