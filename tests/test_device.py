"""`--device` (auto / cpu / cuda[:N]) and reduced-precision scoring, on a CPU-only machine.

The suite never needs a GPU: CUDA itself is not exercised here, only that asking for it without
one is a one-line exit-2 error and that ``auto`` falls back to the CPU.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import oprl_cli.device as device_mod
from oprl_cli.device import current_device, resolve_device, use_device
from oprl_cli.errors import OprlError
from oprl_cli.formats.common import Provenance
from oprl_cli.formats.dataset import read_dataset
from oprl_cli.reward.model import (RewardConfig, RewardModel, load_reward_model,
                                   resolve_precision, save_reward_model)
from reward_helpers import synthetic_dataset, write_synthetic


@pytest.fixture(autouse=True)
def _fresh_device(monkeypatch):
    """Every test starts without a chosen device and leaves none behind."""
    import oprl_cli.reward.model as rm

    monkeypatch.setattr(device_mod, "_CURRENT", [None])
    monkeypatch.setenv("OPRL_DEVICE", "")
    monkeypatch.setattr(rm, "DEFAULT_PRECISION", "float32")  # --precision is process-wide too


def test_resolution_of_every_spelling(monkeypatch):
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device(" CPU ") == torch.device("cpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu")
    assert resolve_device(None) == torch.device("cpu")
    with pytest.raises(OprlError, match="use --device cpu"):
        resolve_device("cuda")
    with pytest.raises(OprlError, match="use --device cpu"):
        resolve_device("cuda:1")
    with pytest.raises(OprlError, match="unknown --device 'gpu'"):
        resolve_device("gpu")
    # with a GPU visible, auto picks it and an index beyond the GPUs is refused
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert resolve_device("auto") == torch.device("cuda")
    assert resolve_device("cuda:0") == torch.device("cuda:0")
    with pytest.raises(OprlError, match="numbered 0..0"):
        resolve_device("cuda:1")


def test_use_device_is_inherited_through_the_environment(monkeypatch):
    import os

    assert current_device() == torch.device("cpu")  # the library default: the CPU
    assert use_device("cpu") == torch.device("cpu")
    assert os.environ["OPRL_DEVICE"] == "cpu"
    monkeypatch.setattr(device_mod, "_CURRENT", [None])  # a worker process: only the env
    assert current_device() == torch.device("cpu")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("device")
    src = write_synthetic(d / "ds.h5", n_episodes=6, mean_len=60)
    ds = read_dataset(src)
    model = RewardModel.create(RewardConfig(members=3, hidden=(16, 8)), ds.obs_dim, ds.act_dim,
                               seed=0)
    mp = save_reward_model(model, d / "rm.h5", Provenance.make(seed=0))
    return d, src, mp


@pytest.mark.parametrize("cmd", [
    ["relabel", "{src}", "--reward", "{mp}"],
    ["fit-reward", "{labels}", "--dataset", "{src}"],
    ["train-policy", "{src}", "--algo", "bc", "--steps", "2"],
])
def test_cuda_without_a_gpu_is_one_line_exit_2(cli, data, tmp_path, cmd):
    d, src, mp = data
    args = [a.format(src=src, mp=mp, labels=d / "missing.h5") for a in cmd]
    r = cli(*args, "--device", "cuda", "-o", str(tmp_path / "out.h5"))
    assert r.code == 2
    assert r.err.strip().splitlines() == [r.err.strip()] and "--device cuda" in r.err
    assert not (tmp_path / "out.h5").exists()


@pytest.mark.parametrize("dev", ["cpu", "auto"])
def test_cpu_and_auto_relabel_like_the_library(cli, data, tmp_path, dev):
    d, src, mp = data
    r = cli("relabel", str(src), "--reward", str(mp), "--device", dev, "-o",
            str(tmp_path / "out.h5"))
    assert r.code == 0, r.err
    ds = read_dataset(src)
    want = load_reward_model(mp).mean_rewards(ds.observations, ds.actions)
    np.testing.assert_array_equal(read_dataset(tmp_path / "out.h5").rewards, want)


def test_models_load_onto_the_cpu_and_save_cpu_arrays(data):
    _, _, mp = data
    m = load_reward_model(mp, device="cpu")
    assert m.device == torch.device("cpu")
    assert all(W.device.type == "cpu" for W, _ in m.layers)
    sd = m.to("cpu").state_dict()
    assert all(isinstance(v, np.ndarray) for v in sd.values())


def test_bfloat16_scoring_is_close_to_float32_and_auto_needs_native_support(monkeypatch):
    ds = synthetic_dataset(n_episodes=4, mean_len=200, seed=1)
    m = RewardModel.create(RewardConfig(members=3), ds.obs_dim, ds.act_dim, seed=0)
    full = m.state_rewards(ds.observations)
    low = m.state_rewards(ds.observations, precision="bfloat16")
    assert low.dtype == np.float32 and low.shape == full.shape
    assert not np.array_equal(low, full)  # it did run in another precision
    scale = np.abs(full).max()
    assert np.abs(low - full).max() < 0.02 * scale
    # the cached bfloat16 weights follow a refit (a new layers list)
    m2 = m.copy()
    m2.layers = [(W * 2, b) for W, b in m2.layers]
    assert not np.allclose(m2.state_rewards(ds.observations[:50], precision="bfloat16"),
                           low[:, :50])
    np.testing.assert_array_equal(m.state_rewards(ds.observations, precision="bfloat16"), low)
    import oprl_cli.reward.model as rm

    monkeypatch.setattr(rm, "native_bfloat16", lambda device=None: False)
    assert resolve_precision("auto") == "float32"
    monkeypatch.setattr(rm, "native_bfloat16", lambda device=None: True)
    assert resolve_precision("auto") == "bfloat16"
    with pytest.raises(OprlError, match="unknown precision"):
        resolve_precision("float8")


def test_relabel_precision_is_recorded_and_bfloat16_stays_close(cli, data, tmp_path):
    d, src, mp = data
    outs = {}
    for p in ("float32", "bfloat16"):
        r = cli("relabel", str(src), "--reward", str(mp), "--precision", p, "-o",
                str(tmp_path / f"{p}.h5"))
        assert r.code == 0, r.err
        outs[p] = read_dataset(tmp_path / f"{p}.h5")
        assert outs[p].meta["reward"]["precision"] == p
    a, b = outs["float32"].rewards, outs["bfloat16"].rewards
    assert not np.array_equal(a, b)
    assert np.abs(a - b).max() < 0.02 * (a.max() - a.min())
    r = cli("relabel", str(src), "--reward", str(mp), "--precision", "float8", "-o",
            str(tmp_path / "x.h5"))
    assert r.code == 2 and "unknown --precision 'float8'" in r.err
    assert len(r.err.strip().splitlines()) == 1 and not (tmp_path / "x.h5").exists()
