"""Reward model: batched forward = naive per-member forward, MC-dropout samples, file round-trip
and rejection of bad files."""

from __future__ import annotations

import shutil

import h5py
import numpy as np
import pytest

from oprl_cli.errors import FormatError, OprlError
from oprl_cli.formats.common import Provenance
from oprl_cli.reward.model import (RewardConfig, RewardModel, load_reward_model,
                                   random_reward_model, save_reward_model)

SMALL = (32, 16, 8)


def naive_rewards(model: RewardModel, obs, acts=None, mask=None, member=0):
    """One network in plain numpy, no batching: the reference the batched pass must equal."""
    x = np.asarray(obs, np.float64)
    if model.config.use_actions:
        a = np.asarray(acts)
        if model.discrete_actions:
            a = np.eye(model.act_dim)[a.astype(int)]
        x = np.concatenate([x, a], axis=1)
    x = (x - model.input_mean.numpy()) / model.input_std.numpy()
    n = len(model.layers)
    for i, (W, b) in enumerate(model.layers):
        x = x @ W[member].numpy().astype(np.float64) + b[member].numpy()
        if i < n - 1:
            x = np.maximum(x, 0.0)
            if i == n - 2 and mask is not None:
                x = x * mask
    return x[:, 0]


@pytest.fixture
def obs():
    return np.random.default_rng(1).normal(size=(5000, 4)).astype(np.float32)


def test_default_config_is_the_papers():
    c = RewardConfig()
    assert (c.kind, c.members, c.hidden, c.use_actions) == ("ensemble", 7, (512, 256, 128, 64, 32),
                                                            False)
    assert (c.dropout, c.mc_samples, c.lr) == (0.5, 30, 5e-5)
    m = RewardModel.create(c, 4, 2, seed=0)
    assert [tuple(W.shape) for W, _ in m.layers] == [(7, 4, 512), (7, 512, 256), (7, 256, 128),
                                                     (7, 128, 64), (7, 64, 32), (7, 32, 1)]


@pytest.mark.parametrize("backend", ["loop", "bmm"])
def test_batched_forward_equals_naive_per_member(obs, backend):
    m = RewardModel.create(RewardConfig(members=5), 4, 2, seed=3)
    m.input_mean = m.input_mean + 0.3  # exercise the standardisation too
    m.input_std = m.input_std * 2.0
    r = m.state_rewards(obs, chunk=777, backend=backend)  # chunk not dividing T
    assert r.shape == (5, 5000) and r.dtype == np.float32
    for j in range(5):
        np.testing.assert_allclose(r[j], naive_rewards(m, obs, member=j), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(m.mean_rewards(obs), r.mean(0), rtol=1e-5, atol=1e-6)
    # members differ: each has its own seed
    assert np.abs(r[0] - r[1]).mean() > 1e-3


def test_state_action_inputs_continuous_and_discrete(obs):
    acts = np.random.default_rng(2).uniform(-1, 1, (5000, 3)).astype(np.float32)
    m = RewardModel.create(RewardConfig(members=2, hidden=SMALL, use_actions=True), 4, 3, 0)
    np.testing.assert_allclose(m.state_rewards(obs, acts)[1], naive_rewards(m, obs, acts,
                               member=1), rtol=1e-4, atol=1e-5)
    with pytest.raises(OprlError, match="pass actions"):
        m.state_rewards(obs)
    d = RewardModel.create(RewardConfig(members=2, hidden=SMALL, use_actions=True), 4, 5, 0,
                           discrete_actions=True)
    ia = np.random.default_rng(3).integers(0, 5, 5000)
    np.testing.assert_allclose(d.state_rewards(obs, ia)[0], naive_rewards(d, obs, ia),
                               rtol=1e-4, atol=1e-5)
    with pytest.raises(OprlError, match=r"\[0, 5\)"):
        d.state_rewards(obs, np.full(5000, 7))


def test_dropout_samples_deterministic_distinct_and_exact_mean(obs):
    m = RewardModel.create(RewardConfig(kind="dropout"), 4, 2, seed=0)
    r = m.state_rewards(obs, seed=5)
    assert r.shape == (30, 5000)
    np.testing.assert_array_equal(r, m.state_rewards(obs, seed=5))  # same seed, same samples
    assert not np.allclose(r, m.state_rewards(obs, seed=6))  # other seed, other masks
    # samples differ from one another
    assert np.min([np.abs(r[i] - r[0]).mean() for i in range(1, 30)]) > 1e-4
    # sample s is the network with mask s on the last hidden layer, for every state
    masks = m.dropout_masks(5)
    assert masks.shape == (30, 32) and set(np.unique(masks)) <= {0.0, 2.0}
    for s in (0, 17):
        np.testing.assert_allclose(r[s], naive_rewards(m, obs, mask=masks[s]), rtol=1e-4,
                                   atol=1e-5)
    np.testing.assert_allclose(m.state_rewards(obs, seed=5, backend="bmm"), r, rtol=1e-5,
                               atol=1e-6)
    # the posterior mean is the no-dropout network; MC samples average close to it
    mean = m.mean_rewards(obs)
    np.testing.assert_allclose(mean, naive_rewards(m, obs), rtol=1e-4, atol=1e-5)
    assert np.abs(r.mean(0) - mean).mean() < 0.2 * np.abs(r - mean).mean()


def test_create_is_seeded():
    a = RewardModel.create(RewardConfig(hidden=SMALL), 4, 2, seed=1)
    b = RewardModel.create(RewardConfig(hidden=SMALL), 4, 2, seed=1)
    c = RewardModel.create(RewardConfig(hidden=SMALL), 4, 2, seed=2)
    for (Wa, _), (Wb, _), (Wc, _) in zip(a.layers, b.layers, c.layers):
        assert np.array_equal(Wa.numpy(), Wb.numpy())
        assert not np.array_equal(Wa.numpy(), Wc.numpy())


def test_copy_is_independent(obs):
    m = RewardModel.create(RewardConfig(hidden=SMALL), 4, 2, seed=1)
    c = m.copy()
    c.layers[0][0].mul_(0.0)
    assert not np.allclose(m.state_rewards(obs), c.state_rewards(obs))


def test_random_reward_model_is_a_single_network(obs):
    m = random_reward_model(4, 2, seed=0)
    assert m.num_samples == 1 and m.mean_rewards(obs).shape == (5000,)
    m2 = random_reward_model(4, 2, seed=0)
    np.testing.assert_array_equal(m.mean_rewards(obs), m2.mean_rewards(obs))


def test_wrong_observation_size_is_a_one_line_error():
    m = RewardModel.create(RewardConfig(hidden=SMALL), 4, 2, seed=0)
    with pytest.raises(OprlError, match="model expects obs_dim 4, dataset has 17"):
        m.state_rewards(np.zeros((10, 17), np.float32))
    with pytest.raises(OprlError, match="model expects obs_dim 4, dataset has 17"):
        m.mean_rewards(np.zeros((10, 17), np.float32))


@pytest.mark.parametrize("cfg", [RewardConfig(hidden=SMALL, members=3),
                                 RewardConfig(kind="dropout", hidden=SMALL, mc_samples=9),
                                 RewardConfig(hidden=SMALL, members=2, use_actions=True)])
def test_save_load_round_trip_gives_identical_outputs(tmp_path, obs, cfg):
    m = RewardModel.create(cfg, 4, 2, seed=4)
    m.input_mean += 0.5
    acts = np.ones((5000, 2), np.float32) if cfg.use_actions else None
    p = save_reward_model(m, tmp_path / "r.h5", Provenance.make(seed=4),
                          metrics={"heldout_accuracy": 0.9, "loss_curve": [0.7, 0.5]})
    back = load_reward_model(p)
    assert back.config == m.config and back.obs_dim == 4 and back.act_dim == 2
    np.testing.assert_array_equal(back.state_rewards(obs, acts, seed=2),
                                  m.state_rewards(obs, acts, seed=2))
    np.testing.assert_array_equal(back.mean_rewards(obs, acts), m.mean_rewards(obs, acts))
    assert back.metrics["heldout_accuracy"] == 0.9
    with h5py.File(p) as h5:  # weights + JSON config, nothing pickled
        assert h5.attrs["kind"] == "reward-model"
        assert all(h5["weights"][k].dtype == np.float32 for k in h5["weights"])
        assert "config" in h5.attrs and "shapes" in h5["weights"].attrs


@pytest.fixture
def model_file(tmp_path):
    m = RewardModel.create(RewardConfig(hidden=SMALL, members=2), 4, 2, seed=0)
    return save_reward_model(m, tmp_path / "good.h5", Provenance.make())


def _one_line(e):
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def test_rejects_file_of_another_kind(tmp_path):
    from oprl_cli.formats.labels import Labels, write_labels

    p = write_labels(Labels.empty("d.h5", "0" * 64), tmp_path / "labels.h5", Provenance.make())
    with pytest.raises(FormatError) as e:
        load_reward_model(p)
    assert "not a 'reward-model' file" in _one_line(e)


def test_rejects_truncated_and_non_hdf5_files(tmp_path, model_file):
    data = model_file.read_bytes()
    t = tmp_path / "trunc.h5"
    t.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError) as e:
        load_reward_model(t)
    assert str(t) in _one_line(e)
    junk = tmp_path / "junk.h5"
    junk.write_text("not hdf5")
    with pytest.raises(FormatError, match="not an HDF5 file"):
        load_reward_model(junk)
    with pytest.raises(FormatError, match="no such file"):
        load_reward_model(tmp_path / "missing.h5")


@pytest.mark.parametrize("tensor", ["layers.2.weight", "layers.0.bias", "input.std"])
def test_rejects_missing_tensor(tmp_path, model_file, tensor):
    p = tmp_path / "bad.h5"
    shutil.copy(model_file, p)
    with h5py.File(p, "a") as h5:
        del h5["weights"][tensor]
    with pytest.raises(FormatError) as e:
        load_reward_model(p)
    assert tensor in _one_line(e)


def test_rejects_misshapen_tensor_nan_and_bad_config(tmp_path, model_file):
    import json

    p = tmp_path / "shape.h5"
    shutil.copy(model_file, p)
    with h5py.File(p, "a") as h5:  # consistent with its own table, not with the config
        g = h5["weights"]
        del g["layers.1.weight"]
        g.create_dataset("layers.1.weight", data=np.zeros((2, 32, 5), np.float32))
        shapes = json.loads(g.attrs["shapes"])
        shapes["layers.1.weight"] = [2, 32, 5]
        g.attrs["shapes"] = json.dumps(shapes)
    with pytest.raises(FormatError, match="layers.1.weight"):
        load_reward_model(p)
    p2 = tmp_path / "nan.h5"
    shutil.copy(model_file, p2)
    with h5py.File(p2, "a") as h5:
        h5["weights"]["layers.0.weight"][0, 0, 0] = np.nan
    with pytest.raises(FormatError, match="NaN"):
        load_reward_model(p2)
    p3 = tmp_path / "cfg.h5"
    shutil.copy(model_file, p3)
    with h5py.File(p3, "a") as h5:
        cfg = json.loads(h5.attrs["config"])
        cfg["kind"] = "gaussian-process"
        h5.attrs["config"] = json.dumps(cfg)
    with pytest.raises(FormatError, match="unknown reward model kind"):
        load_reward_model(p3)


def test_config_validation():
    with pytest.raises(OprlError, match="kind"):
        RewardConfig(kind="svm").validate()
    with pytest.raises(OprlError, match="dropout"):
        RewardConfig(dropout=1.0).validate()
    with pytest.raises(OprlError, match="hidden"):
        RewardConfig(hidden=()).validate()
    assert RewardConfig.from_dict(RewardConfig(hidden=[8, 4]).to_dict()) == \
        RewardConfig(hidden=(8, 4))
