"""Fitting: labels -> pairs, Bradley-Terry learning, warm starts, per-member shuffles, accuracy,
and the `oprl fit-reward` command."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from oprl_cli.errors import FormatError, OprlError
from oprl_cli.formats.common import Provenance
from oprl_cli.formats.dataset import dataset_sha256, write_dataset
from oprl_cli.formats.dataset_type import Dataset
from oprl_cli.formats.labels import Labels, write_labels
from oprl_cli.reward.fit import bt_loss, fit_reward, labels_to_pairs, pair_accuracy, true_returns
from oprl_cli.reward.model import RewardConfig, RewardModel, load_reward_model, save_reward_model

EP = 200  # episode length of the synthetic data
L = 20  # snippet length used in these tests


def line_dataset(T=6000, seed=0, obs_dim=2):
    """A point moving on a line in [-1, 1] (position, velocity) with a bump-shaped ground-truth
    reward exp(-4 (x - 0.3)^2): learning it needs more than a monotone trend."""
    rng = np.random.default_rng(seed)
    x = np.zeros(T)
    v = np.zeros(T)
    p = vel = 0.0
    for t in range(T):
        if t % EP == 0:
            p, vel = rng.uniform(-1, 1), 0.0
        vel = 0.8 * vel + 0.2 * rng.uniform(-1, 1)
        p = float(np.clip(p + 0.05 * vel, -1, 1))
        x[t], v[t] = p, vel
    obs = np.stack([x, v] + [rng.normal(size=T)] * (obs_dim - 2), 1).astype(np.float32)
    tout = np.zeros(T, bool)
    tout[EP - 1::EP] = True
    return Dataset(obs, rng.uniform(-1, 1, (T, 1)).astype(np.float32),
                   np.exp(-4 * (x - 0.3) ** 2).astype(np.float32), np.zeros(T, bool), tout,
                   obs.copy(), {}, {"name": "line"})


def random_starts(ds, n, seed, length=L):
    rng = np.random.default_rng(seed)
    return rng.integers(0, len(ds) // EP, n) * EP + rng.integers(0, EP - length + 1, n)


def oracle_labels(ds, sa, sb, length=L, dataset="line", sha=""):
    ra, rb = true_returns(ds, sa, length), true_returns(ds, sb, length)
    n = len(sa)
    return Labels(dataset=dataset, dataset_sha256=sha, pool_sha256=None, start_a=sa,
                  start_b=sb, length=np.full(n, length), pair_index=np.full(n, -1),
                  label=np.where(ra > rb, 0, 1).astype(np.int8), teacher=["oracle:gt"] * n,
                  time=np.zeros(n))


@pytest.fixture(scope="module")
def ds():
    return line_dataset()


@pytest.fixture(scope="module")
def heldout(ds):
    return random_starts(ds, 600, 99), random_starts(ds, 600, 98), L


# ---- labels -> pairs ----------------------------------------------------------------------------

def test_labels_to_pairs_targets_skip_and_padding(ds):
    lab = Labels(dataset="line", dataset_sha256="", pool_sha256=None,
                 start_a=[0, 10, 20, 30], start_b=[100, 110, 120, 130], length=[3, 3, 3, 2],
                 pair_index=[-1] * 4, label=[0, 1, -1, 2], teacher=["t"] * 4, time=[0] * 4)
    a, b, t = labels_to_pairs(ds, lab)
    np.testing.assert_array_equal(t, [1.0, 0.0, 0.5])  # skipped dropped, equal = 0.5
    np.testing.assert_array_equal(a, [[0, 1, 2], [10, 11, 12], [30, 31, -1]])
    np.testing.assert_array_equal(b[2], [130, 131, -1])


def test_labels_outside_the_dataset_are_rejected(ds):
    lab = oracle_labels(ds, np.array([0]), np.array([1]))
    lab.start_a[0] = len(ds) - 5
    with pytest.raises(FormatError, match="outside the dataset"):
        labels_to_pairs(ds, lab)


def test_label_snippet_bounds_are_exact(ds):
    """A labelled snippet ending on the dataset's last row is used; one row further is refused."""
    T = len(ds)
    lab = oracle_labels(ds, np.array([T - L]), np.array([0]))
    idx_a, idx_b, _ = labels_to_pairs(ds, lab)
    assert idx_a[0, -1] == T - 1 and idx_b[0, 0] == 0
    for sa, sb in ((T - L + 1, 0), (0, T - L + 1)):
        lab = oracle_labels(ds, np.array([0]), np.array([1]))
        lab.start_a[0], lab.start_b[0] = sa, sb
        with pytest.raises(FormatError, match="outside the dataset"):
            labels_to_pairs(ds, lab)


def test_bt_loss_matches_hand_computation():
    ra = torch.tensor([[2.0, 0.0, 1.0]])
    rb = torch.tensor([[0.0, 0.0, 3.0]])
    t = torch.tensor([1.0, 0.5, 0.0])
    want = np.mean([np.log1p(np.exp(-2.0)), np.log(2.0), np.log1p(np.exp(-2.0))])
    assert float(bt_loss(ra, rb, t)[0]) == pytest.approx(want, rel=1e-6)


# ---- accuracy ------------------------------------------------------------------------------------

def test_pair_accuracy_against_hand_computed_returns():
    """A model whose reward is exactly relu(x0): predicted returns are known by hand."""
    T = 40
    x0 = np.linspace(0, 1, T).astype(np.float32)
    obs = np.stack([x0, np.zeros(T, np.float32)], 1)
    gt = np.where(np.arange(T) < 20, x0, -x0).astype(np.float32)  # agrees on rows < 20 only
    d = Dataset(obs, np.zeros((T, 1), np.float32), gt, np.zeros(T, bool),
                np.eye(1, T, T - 1, dtype=bool)[0], obs.copy())
    cfg = RewardConfig(members=1, hidden=(1,), normalize=False)
    layers = [(np.array([[[1.0], [0.0]]], np.float32), np.zeros((1, 1), np.float32)),
              (np.ones((1, 1, 1), np.float32), np.zeros((1, 1), np.float32))]
    m = RewardModel(cfg, 2, 1, layers)
    np.testing.assert_allclose(m.mean_rewards(obs), x0, atol=1e-6)
    # pairs (A, B): rows<20 -> right order; rows>=20 -> GT reversed, model wrong
    sa = np.array([10, 0, 30, 20])
    sb = np.array([0, 10, 20, 30])
    assert pair_accuracy(m, d, sa, sb, 5) == pytest.approx(0.5)
    assert pair_accuracy(m, d, sa[:2], sb[:2], 5) == 1.0
    assert pair_accuracy(m, d, sa[2:], sb[2:], 5) == 0.0
    # GT ties are left out
    d2 = d.with_rewards(np.zeros(T, np.float32), {})
    assert np.isnan(pair_accuracy(m, d2, sa, sb, 5))


# ---- learning ------------------------------------------------------------------------------------

def test_heldout_accuracy_rises_with_labels(ds, heldout):
    accs = {}
    for n in (5, 50):
        sa, sb = random_starts(ds, n, 1000 + n), random_starts(ds, n, 2000 + n)
        _, met = fit_reward(ds, oracle_labels(ds, sa, sb), RewardConfig(epochs=10), seed=0,
                            heldout=heldout)
        accs[n] = met["heldout_accuracy"]
        assert met["heldout_pairs"] == 600 and met["pairs"] == n
        assert met["final_loss"] < np.log(2)  # better than chance on its own labels
    assert accs[50] > 0.85, accs
    assert accs[50] > accs[5] + 0.08, accs


def test_dropout_model_learns(ds, heldout):
    sa, sb = random_starts(ds, 40, 7), random_starts(ds, 40, 8)
    m, met = fit_reward(ds, oracle_labels(ds, sa, sb), RewardConfig(kind="dropout", epochs=8),
                        seed=0, heldout=heldout)
    assert met["heldout_accuracy"] > 0.8, met
    assert m.state_rewards(ds.observations[:100]).shape == (30, 100)


def test_fit_is_deterministic_per_seed(ds):
    sa, sb = random_starts(ds, 8, 3), random_starts(ds, 8, 4)
    lab = oracle_labels(ds, sa, sb)
    cfg = RewardConfig(members=3, hidden=(32, 16), epochs=2)
    a, _ = fit_reward(ds, lab, cfg, seed=5)
    b, _ = fit_reward(ds, lab, cfg, seed=5)
    c, _ = fit_reward(ds, lab, cfg, seed=6)
    x = ds.observations[:500]
    np.testing.assert_array_equal(a.state_rewards(x), b.state_rewards(x))
    assert not np.allclose(a.state_rewards(x), c.state_rewards(x))
    dcfg = RewardConfig(kind="dropout", hidden=(32, 16), epochs=2)
    d1, _ = fit_reward(ds, lab, dcfg, seed=5)
    d2, _ = fit_reward(ds, lab, dcfg, seed=5)
    np.testing.assert_array_equal(d1.state_rewards(x, seed=1), d2.state_rewards(x, seed=1))


def test_each_member_draws_its_own_shuffle(ds):
    """Two members starting from identical weights: with minibatches they end up different
    (different orders), with one full batch they stay equal (order does not matter)."""
    sa, sb = random_starts(ds, 12, 5), random_starts(ds, 12, 6)
    lab = oracle_labels(ds, sa, sb)
    init = RewardModel.create(RewardConfig(members=2, hidden=(32, 16)), 2, 1, seed=0)
    init.input_mean = torch.from_numpy(ds.observations.mean(0))
    init.input_std = torch.from_numpy(ds.observations.std(0))
    init.layers = [(W[:1].repeat(2, 1, 1), b[:1].repeat(2, 1)) for W, b in init.layers]
    x = ds.observations[:300]
    r0 = init.state_rewards(x)
    assert np.array_equal(r0[0], r0[1])
    def spread(cfg):
        r = fit_reward(ds, lab, cfg, 0, init=init)[0].state_rewards(x)
        return np.abs(r[0] - r[1]).max(), np.abs(r - r0).max()

    d_mini, moved = spread(RewardConfig(epochs=2, batch_size=3, lr=1e-3))
    assert moved > 0.01 and d_mini > 0.1 * moved
    # full batch: only rounding differs (Adam amplifies it a little on tiny gradients)
    d_full, moved = spread(RewardConfig(epochs=2, batch_size=12, lr=1e-3))
    assert moved > 0.01 and d_full < 0.02 * d_mini
    # bootstrap: each member its own resample, so different even with full batches
    d_boot, _ = spread(RewardConfig(epochs=2, batch_size=12, lr=1e-3, bootstrap=True))
    assert d_boot > 10 * d_full


def test_warm_start_keeps_weights_and_improves(ds, heldout):
    sa, sb = random_starts(ds, 30, 11), random_starts(ds, 30, 12)
    lab5 = oracle_labels(ds, sa[:5], sb[:5])
    lab30 = oracle_labels(ds, sa, sb)
    m0, _ = fit_reward(ds, lab5, RewardConfig(), seed=0)
    before = [W.clone() for W, _ in m0.layers]
    _, init_met = fit_reward(ds, lab30, RewardConfig(epochs=0), seed=0, init=m0)  # no update
    m1, met = fit_reward(ds, lab30, RewardConfig(epochs=1), seed=0, init=m0)
    # init untouched; the refit starts from it (one epoch of Adam at lr 5e-5 moves each weight
    # by at most ~30 x lr) and keeps its input statistics
    for (W, _), B in zip(m0.layers, before):
        assert torch.equal(W, B)
    for (W1, _), (W0, _) in zip(m1.layers, m0.layers):
        assert 0 < float((W1 - W0).abs().max()) < 30 * 5e-5 * 1.5
    assert torch.equal(m1.input_mean, m0.input_mean)
    assert met["warm_start"] and met["epochs"] == 1 and met["steps"] == 30
    assert met["final_loss"] < init_met["final_loss"] - 0.01
    # a fresh model after one epoch is much worse than the warm-started one
    fresh, fmet = fit_reward(ds, lab30, RewardConfig(epochs=1), seed=0)
    assert met["final_loss"] < fmet["final_loss"]


def test_warm_start_refuses_other_observation_size(ds):
    m = RewardModel.create(RewardConfig(hidden=(8,)), 4, 1, seed=0)
    lab = oracle_labels(ds, random_starts(ds, 3, 1), random_starts(ds, 3, 2))
    with pytest.raises(OprlError, match="model expects obs_dim 4, dataset has 2"):
        fit_reward(ds, lab, RewardConfig(epochs=1), seed=0, init=m)


def test_all_skipped_labels_is_an_error(ds):
    lab = oracle_labels(ds, random_starts(ds, 3, 1), random_starts(ds, 3, 2))
    lab.label[:] = -1
    with pytest.raises(OprlError, match="no usable labels"):
        fit_reward(ds, lab, RewardConfig(), seed=0)


# ---- the command ---------------------------------------------------------------------------------

@pytest.fixture
def files(tmp_path, ds):
    """dataset.h5, labels.h5 (20 oracle pairs), pool.h5 (held-out pairs) in tmp_path."""
    from oprl_cli.formats.pool import write_pool
    from oprl_cli.reward.pool import PoolSpec, pool_for_dataset

    dpath = write_dataset(ds, tmp_path / "line.h5", Provenance.make())
    sha = dataset_sha256(dpath)
    sa, sb = random_starts(ds, 20, 1), random_starts(ds, 20, 2)
    lpath = write_labels(oracle_labels(ds, sa, sb, dataset="line.h5", sha=sha),
                         tmp_path / "line.labels.h5", Provenance.make())
    pool = pool_for_dataset(ds, PoolSpec(length=L, snippets=100, pairs=200, heldout=300),
                            "line.h5", sha)
    ppath = write_pool(pool, tmp_path / "line.pool.h5", Provenance.make())
    return tmp_path, dpath, lpath, ppath


FAST = ["--hidden", "32,16", "--members", "3"]


def test_cli_fits_and_prints_the_path(files, cli, monkeypatch):
    tmp, dpath, lpath, ppath = files
    monkeypatch.chdir(tmp)  # the labels record the dataset as "line.h5"
    out = tmp / "r.h5"
    r = cli("fit-reward", lpath, "-o", out, *FAST, "--epochs", "3")
    assert r.code == 0, r.err
    assert r.out == f"{out}\n"
    m = load_reward_model(out)
    assert m.config.hidden == (32, 16) and m.config.members == 3 and m.obs_dim == 2
    assert m.metrics["pairs"] == 20 and m.metrics["epochs"] == 3
    # default output beside the labels, never overwriting; labels path from stdin
    r = cli("fit-reward", *FAST, "--epochs", "1", input=f"{lpath}\n")
    assert r.code == 0, r.err
    assert r.out.strip() == str(tmp / "line.reward.h5")
    r = cli("fit-reward", lpath, *FAST, "--epochs", "1")
    assert r.out.strip() == str(tmp / "line.reward-2.h5")


def test_cli_heldout_accuracy_json_and_warm_start(files, cli):
    tmp, dpath, lpath, ppath = files
    r = cli("fit-reward", lpath, "--dataset", dpath, "--pool", ppath, "-o", tmp / "a.h5",
            *FAST, "--epochs", "5", "--lr", "1e-3", "--json")
    assert r.code == 0, r.err
    obj = json.loads(r.out)
    assert obj["output"] == str(tmp / "a.h5") and obj["heldout_pairs"] == 300
    assert 0.75 < obj["heldout_accuracy"] <= 1.0, obj
    assert "held-out pairwise accuracy" in r.err
    r = cli("fit-reward", lpath, "--dataset", dpath, "--init", tmp / "a.h5", "-o", tmp / "b.h5",
            "--json")
    assert r.code == 0, r.err
    obj = json.loads(r.out)
    assert obj["warm_start"] is True and obj["epochs"] == 1  # the paper's 1 epoch per round
    assert load_reward_model(tmp / "b.h5").config.hidden == (32, 16)  # kept from --init
    r = cli("fit-reward", lpath, "--dataset", dpath, "--init", tmp / "a.h5", "--kind",
            "dropout", "-o", tmp / "c.h5")
    assert r.code == 2 and "contradicts --init" in r.err


def _bad(r, *words):
    assert r.code == 2, (r.code, r.err)
    assert r.out == ""
    lines = r.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("oprl: error:"), r.err
    for w in words:
        assert w in lines[0], lines[0]


def test_cli_bad_inputs_exit_2_with_one_line(files, cli, tmp_path_factory):
    tmp, dpath, lpath, ppath = files
    sha = dataset_sha256(dpath)
    empty = write_labels(Labels.empty("line.h5", sha), tmp / "empty.h5", Provenance.make())
    _bad(cli("fit-reward", empty, "--dataset", dpath, "-o", tmp / "x.h5"), "no usable labels")
    # labels for another dataset
    other = write_dataset(line_dataset(seed=1), tmp / "other.h5", Provenance.make())
    _bad(cli("fit-reward", lpath, "--dataset", other, "-o", tmp / "x.h5"), "another dataset")
    # model of another observation size as --init
    m4 = RewardModel.create(RewardConfig(hidden=(8,)), 4, 1, seed=0)
    p4 = save_reward_model(m4, tmp / "m4.h5", Provenance.make())
    _bad(cli("fit-reward", lpath, "--dataset", dpath, "--init", p4, "-o", tmp / "x.h5"),
         "model expects obs_dim 4", "has 2")
    # not a reward model as --init; not a labels file; bad --hidden; existing output
    _bad(cli("fit-reward", lpath, "--dataset", dpath, "--init", lpath, "-o", tmp / "x.h5"),
         "not a 'reward-model' file")
    _bad(cli("fit-reward", dpath, "-o", tmp / "x.h5"), "not a 'labels' file")
    _bad(cli("fit-reward", lpath, "--dataset", dpath, "--hidden", "64,x"), "--hidden")
    _bad(cli("fit-reward", lpath, "--dataset", dpath, "-o", lpath), "already exists")
    assert not (tmp / "x.h5").exists()


def test_fit_refuses_labels_of_another_dataset(files):
    from oprl_cli.formats.dataset import read_dataset
    from oprl_cli.formats.labels import read_labels

    tmp, dpath, lpath, _ = files
    ds = read_dataset(dpath)
    lab = read_labels(lpath)
    fit_reward(ds, lab, RewardConfig(hidden=(8,), members=1, epochs=1), seed=0)  # matches
    lab.dataset_sha256 = "f" * 64
    with pytest.raises(FormatError, match="labels are for another dataset"):
        fit_reward(ds, lab, RewardConfig(hidden=(8,), members=1, epochs=1), seed=0)
