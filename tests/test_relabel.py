"""`oprl relabel`: rewards replaced, everything else kept, in the input's format."""

from __future__ import annotations

import json

import numpy as np
import pytest

from oprl_cli.formats.common import Provenance, sha256_file
from oprl_cli.formats.dataset import read_dataset, write_dataset
from oprl_cli.relabelling import is_relabelled, normalize_rewards, relabel
from rl_fixtures import pendulum


def _same_but_rewards(a, b):
    for name in ("observations", "next_observations", "actions", "terminals", "timeouts"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert sorted(a.infos) == sorted(b.infos)
    for k in a.infos:
        np.testing.assert_array_equal(a.infos[k], b.infos[k], err_msg=k)
    ma = {k: v for k, v in a.meta.items() if k not in ("reward", "minari_id")}
    mb = {k: v for k, v in b.meta.items() if k not in ("reward", "minari_id")}
    assert json.dumps(ma, sort_keys=True, default=str) == json.dumps(mb, sort_keys=True, default=str)


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    d = tmp_path_factory.mktemp("relabel")
    ds = pendulum(episodes=3, steps=15)
    ds.meta["gt_reward"] = None
    h5 = write_dataset(ds, d / "pend.h5", Provenance.make(seed=0))
    mi = write_dataset(ds, d / "pend-minari", Provenance.make(seed=0))
    return {"hdf5": h5, "minari": mi}


@pytest.mark.parametrize("fmt", ["hdf5", "minari"])
def test_round_trip_keeps_everything_but_rewards(cli, tmp_path, sources, fmt):
    src = sources[fmt]
    out = tmp_path / ("z.h5" if fmt == "hdf5" else "z-minari")
    r = cli("relabel", str(src), "--reward", "zero", "-o", str(out), "--json")
    assert r.code == 0, r.err
    assert json.loads(r.out)["output"] == str(out)
    a, b = read_dataset(src), read_dataset(out)
    assert b.source_format == a.source_format == ("minari" if fmt == "minari" else "hdf5")
    _same_but_rewards(a, b)
    assert (b.rewards == 0).all() and not (a.rewards == 0).all()
    assert b.meta["reward"]["source"] == "zero" and is_relabelled(b.meta)
    # provenance names the input by its SHA-256
    assert list(b.provenance["inputs"].values()) == [sha256_file(src)]
    # and back to the ground truth: the stored rewards of the original
    r = cli("relabel", str(src), "--reward", "gt", "-o", str(tmp_path / "g.h5"))
    assert r.code == 0, r.err
    np.testing.assert_array_equal(read_dataset(tmp_path / "g.h5").rewards, a.rewards)


def test_avg_is_the_gt_mean_and_default_output_is_beside_the_input(cli, sources):
    src = sources["hdf5"]
    r = cli("relabel", str(src), "--reward", "avg")
    assert r.code == 0, r.err
    out = r.out.strip()
    assert out.endswith("pend.relabeled.h5")
    a, b = read_dataset(src), read_dataset(out)
    np.testing.assert_allclose(b.rewards, a.rewards.astype(np.float64).mean(), rtol=1e-6)
    r2 = cli("relabel", str(src), "--reward", "avg")  # never overwrites: numbered
    assert r2.code == 0 and r2.out.strip().endswith("pend.relabeled-2.h5")


def test_normalizations():
    r = np.array([1.0, 2.0, 3.0, 6.0])
    s, info = normalize_rewards(r, "standard")
    assert abs(s.mean()) < 1e-6 and abs(s.std() - 1) < 1e-6 and info["offset"] == 3.0
    m, _ = normalize_rewards(r, "minmax")
    np.testing.assert_allclose(m, [0, 0.2, 0.4, 1.0], rtol=1e-6)
    z, _ = normalize_rewards(np.full(4, 5.0), "standard")
    assert (z == 0).all()  # a constant reward has no spread


def test_gt_is_recomputed_after_a_relabel_when_the_task_is_known():
    from oprl_cli.envs import task_rewards as rw

    ds = pendulum(episodes=2, steps=10)
    ds.meta["gt_reward"] = "maze-dense"  # exp(-|xy - goal|) works on any 2+-dim observation
    ds.meta["goal"] = [0.0, 0.0]
    z = relabel(ds, "zero", normalize="none")
    g = relabel(z, "gt")
    want = rw.get_task_reward("maze-dense").fn(ds.observations, ds.actions,
                                                         ds.next_observations, ds.meta)
    np.testing.assert_array_equal(g.rewards, want)
    assert g.meta["reward"]["gt_from"] == "task:maze-dense"
    assert not is_relabelled(g.meta)


def test_a_task_reward_relabels_and_the_gt_stays_the_datasets(cli, tmp_path):
    from oprl_cli.envs import task_rewards as rw

    src = tmp_path / "open.h5"
    assert cli("collect", "maze2d-open", "--steps", "600", "--seed", "0", "-o", src).code == 0
    ds = read_dataset(src)
    t = relabel(ds, "task:orbit-ccw")
    want = rw.get_task_reward("orbit-ccw").fn(ds.observations, ds.actions,
                                               ds.next_observations, ds.meta)
    np.testing.assert_array_equal(t.rewards, want)
    assert np.abs(want).sum() > 0
    assert t.meta["reward"]["source"] == "task:orbit-ccw" and is_relabelled(t.meta)
    # the ground truth of the relabelled copy is still the dataset's own (maze-dense)
    np.testing.assert_allclose(relabel(t, "gt").rewards, ds.rewards, rtol=1e-6)
    # through the CLI, and an unknown task name is one line naming the choices
    out = tmp_path / "t.h5"
    r = cli("relabel", str(src), "--reward", "task:orbit-cw", "-o", str(out))
    assert r.code == 0, r.err
    got = read_dataset(out)
    assert got.meta["reward"]["source"] == "task:orbit-cw"
    np.testing.assert_array_equal(got.rewards, -want)
    r = cli("relabel", str(src), "--reward", "task:nope", "-o", str(tmp_path / "n.h5"))
    assert r.code == 2 and "orbit-ccw" in r.err and len(r.err.strip().splitlines()) == 1


def test_gt_of_a_relabelled_dataset_without_gt_reward_exits_2(cli, tmp_path, sources):
    z = tmp_path / "z.h5"
    assert cli("relabel", str(sources["hdf5"]), "--reward", "zero", "-o", str(z)).code == 0
    r = cli("relabel", str(z), "--reward", "gt", "-o", str(tmp_path / "g.h5"))
    assert r.code == 2 and "relabelled" in r.err and len(r.err.strip().splitlines()) == 1


def test_gt_cannot_be_recomputed_when_it_is_the_env_reward(cli, tmp_path):
    src = write_dataset(pendulum(episodes=2, steps=5), tmp_path / "p.h5", Provenance.make())
    z = tmp_path / "z.h5"
    assert cli("relabel", str(src), "--reward", "avg", "-o", str(z)).code == 0
    r = cli("relabel", str(z), "--reward", "gt", "-o", str(tmp_path / "g.h5"))
    assert r.code == 2 and "environment's reward" in r.err and len(r.err.strip().splitlines()) == 1


def test_random_and_model_rewards(cli, tmp_path, sources):
    from oprl_cli.reward import model as model_mod

    src = sources["hdf5"]
    a = cli("relabel", str(src), "--reward", "random", "--seed", "3", "-o", str(tmp_path / "a.h5"))
    b = cli("relabel", str(src), "--reward", "random", "--seed", "3", "-o", str(tmp_path / "b.h5"))
    c = cli("relabel", str(src), "--reward", "random", "--seed", "4", "-o", str(tmp_path / "c.h5"))
    assert a.code == b.code == c.code == 0, a.err
    ra, rb, rc = (read_dataset(tmp_path / f"{n}.h5").rewards for n in "abc")
    np.testing.assert_array_equal(ra, rb)
    assert not np.allclose(ra, rc) and ra.std() > 0
    # a saved reward model: its posterior mean, standardised, with the model's SHA-256 recorded
    ds = read_dataset(src)
    model = model_mod.RewardModel.create(model_mod.RewardConfig(members=3, hidden=(16, 8)),
                                         ds.obs_dim, ds.act_dim, seed=0)
    mp = model_mod.save_reward_model(model, tmp_path / "rm.h5", Provenance.make(seed=0))
    r = cli("relabel", str(src), "--reward", str(mp), "--normalize", "standard", "-o",
            str(tmp_path / "m.h5"), "--json")
    assert r.code == 0, r.err
    m = read_dataset(tmp_path / "m.h5")
    want = model.mean_rewards(ds.observations, ds.actions)
    want = (want - want.mean()) / want.std()
    np.testing.assert_allclose(m.rewards, want, rtol=1e-4, atol=1e-4)
    rec = m.meta["reward"]
    assert rec["source"] == "model" and rec["model_sha256"] == sha256_file(mp)
    assert rec["normalize"] == "standard"
    assert sha256_file(mp) in m.provenance["inputs"].values()
    _same_but_rewards(ds, m)


@pytest.mark.parametrize("args, msg", [
    (["--reward", "nonsense"], "neither one of zero"),
    (["--reward", "zero", "--normalize", "loud"], "unknown --normalize"),
])
def test_bad_input_exits_2_with_one_line(cli, tmp_path, sources, args, msg):
    r = cli("relabel", str(sources["hdf5"]), *args, "-o", str(tmp_path / "x.h5"))
    assert r.code == 2 and msg in r.err and len(r.err.strip().splitlines()) == 1, r.err


@pytest.fixture(scope="module")
def ensemble_files(tmp_path_factory):
    """Reward-model files of each input kind: state-only, state-action, discrete actions."""
    from oprl_cli.reward import model as model_mod

    d = tmp_path_factory.mktemp("scorers")
    out = {}
    for name, use_actions, discrete in (("state", False, False), ("state-action", True, False),
                                        ("discrete", True, True)):
        cfg = model_mod.RewardConfig(members=3, hidden=(16, 8), use_actions=use_actions)
        act_dim = 4 if discrete else 2
        in_dim = 5 + (act_dim if use_actions else 0)
        rng = np.random.default_rng(1)  # a standardisation that is not the identity
        m = model_mod.RewardModel.create(cfg, 5, act_dim, seed=2, discrete_actions=discrete,
                                         input_mean=rng.normal(size=in_dim),
                                         input_std=rng.uniform(0.5, 2.0, size=in_dim))
        out[name] = (model_mod.save_reward_model(m, d / f"{name}.h5", Provenance.make(seed=0)),
                     discrete)
    return out


@pytest.mark.parametrize("kind", ["state", "state-action", "discrete"])
def test_relabelling_scores_without_torch_bit_for_bit(kind, ensemble_files):
    """An ensemble on the CPU in float32 is scored through the compiled forward pass over
    numpy arrays (no torch): the same rewards, bit for bit, as the torch model's, across the
    forward pass's slabs of rows."""
    from oprl_cli.reward.model import (COMPILED_SLAB, CpuEnsembleScorer, load_reward_model,
                                       open_scorer)

    path, discrete = ensemble_files[kind]
    rng = np.random.default_rng(0)
    T = COMPILED_SLAB + 1234 if kind == "state-action" else 5000
    obs = rng.normal(size=(T, 5)).astype(np.float32)
    acts = rng.integers(0, 4, T) if discrete else rng.uniform(-1, 1, (T, 2)).astype(np.float32)
    sc = open_scorer(path)
    assert isinstance(sc, CpuEnsembleScorer)
    want = load_reward_model(path).mean_rewards(obs, acts)
    got = sc.mean_rewards(obs, acts)
    assert got.dtype == want.dtype == np.float32 and got.shape == (T,)
    np.testing.assert_array_equal(got, want)
    assert np.unique(got).size > T // 2  # the rewards do vary


def test_relabelling_falls_back_to_the_torch_model_where_it_must(ensemble_files, tmp_path,
                                                                   monkeypatch):
    from oprl_cli import runtime
    from oprl_cli.formats.common import Provenance as P
    from oprl_cli.reward import model as model_mod

    path = ensemble_files["state"][0]
    monkeypatch.setenv("OPRL_ENGINE", "torch")
    assert isinstance(model_mod.open_scorer(path), model_mod.RewardModel)
    monkeypatch.delenv("OPRL_ENGINE")
    monkeypatch.setattr(model_mod, "DEFAULT_PRECISION", "bfloat16")
    assert isinstance(model_mod.open_scorer(path), model_mod.RewardModel)
    monkeypatch.setattr(model_mod, "DEFAULT_PRECISION", "float32")
    monkeypatch.setattr(runtime.ensure(), "threads", 1)  # the forward pass's serial path
    assert isinstance(model_mod.open_scorer(path), model_mod.RewardModel)
    monkeypatch.undo()
    drop = model_mod.RewardModel.create(model_mod.RewardConfig(kind="dropout", hidden=(8,)), 5,
                                        2, seed=0)
    dp = model_mod.save_reward_model(drop, tmp_path / "drop.h5", P.make(seed=0))
    assert isinstance(model_mod.open_scorer(dp), model_mod.RewardModel)


def test_oprl_relabel_with_a_model_never_imports_torch(ensemble_files, sources, tmp_path):
    """The CLI's relabelling on the CPU: the rewards are the torch model's and torch was never
    imported (its import is 1.5 s of a 1M-row relabelling's start-up)."""
    import subprocess
    import sys

    from oprl_cli.reward.model import load_reward_model

    src = sources["hdf5"]
    ds = read_dataset(src)
    from oprl_cli.reward import model as model_mod

    m = model_mod.RewardModel.create(model_mod.RewardConfig(members=3, hidden=(16, 8)),
                                     ds.obs_dim, ds.act_dim, seed=5)
    mp = model_mod.save_reward_model(m, tmp_path / "rm.h5", Provenance.make(seed=0))
    out = tmp_path / "r.h5"
    code = ("import sys\nfrom oprl_cli.cli import main\ntry:\n    main(sys.argv[1:])\n"
            "except SystemExit as e:\n    assert not e.code, e.code\n"
            "print('torch imported:', 'torch' in sys.modules, file=sys.stderr)")
    p = subprocess.run([sys.executable, "-c", code, "relabel", str(src), "--reward", str(mp),
                        "-o", str(out)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "torch imported: False" in p.stderr, p.stderr
    np.testing.assert_array_equal(read_dataset(out).rewards,
                                  load_reward_model(mp).mean_rewards(ds.observations, ds.actions))
    assert read_dataset(out).meta["reward"]["precision"] == "float32"
