"""Minari datasets as the hub ships them: by id from the local root, every stage on them.

The datasets are small hub-layout fixtures (tests/minari_hub.py) written with Minari itself;
nothing is downloaded.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

import minari_hub as mh
from oprl_cli.formats.dataset import open_dataset, read_dataset
from oprl_cli.formats.minari import minari_id_output
from oprl_cli.formats.dataset_type import evaluation_env_spec
from oprl_cli.formats.sources import is_minari_id


@pytest.fixture(scope="module")
def hub(tmp_path_factory):
    return mh.build_hub(tmp_path_factory.mktemp("minari-root"))


@pytest.fixture
def root(hub, monkeypatch, tmp_path):
    """The hub fixtures as the local Minari root; the current folder is a fresh one."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(hub))
    monkeypatch.chdir(tmp_path)
    return hub


def _minari():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import minari
    return minari


@pytest.mark.parametrize("dsid", list(mh.BUILDERS))
def test_hub_layouts_read_by_id(root, cli, dsid):
    assert is_minari_id(dsid)
    ds = read_dataset(dsid)
    mds = _minari().load_dataset(dsid)  # the fixture is what Minari itself reads
    assert len(ds) == mds.total_steps and ds.num_episodes == mds.total_episodes
    assert ds.obs_dim == mh.OBS_DIM[dsid] and ds.act_dim == mh.ACT_DIM[dsid]
    ep = next(iter(mds.iterate_episodes()))
    o = ep.observations["observation"] if isinstance(ep.observations, dict) else ep.observations
    np.testing.assert_allclose(ds.observations[: len(ep.rewards)], o[:-1], rtol=1e-6)
    np.testing.assert_allclose(ds.next_observations[len(ep.rewards) - 1], o[-1], rtol=1e-6)
    np.testing.assert_allclose(ds.rewards[: len(ep.rewards)], ep.rewards, rtol=1e-6)
    assert ds.meta["minari_id"] == dsid
    assert (ds.meta["eval_env_spec"] is None) == (dsid == mh.HALFCHEETAH)
    assert evaluation_env_spec(ds.meta)["id"] == {mh.POINTMAZE: "PointMaze_UMaze-v3",
                                                  mh.HALFCHEETAH: "HalfCheetah-v5",
                                                  mh.KITCHEN: "FrankaKitchen-v1"}[dsid]
    if dsid == mh.POINTMAZE:
        assert sorted(ds.infos) == ["goal", "qpos", "qvel", "success"]
        assert ds.meta["ref_max_score"] == pytest.approx(161.86)
    r = cli("info", dsid, "--json")
    assert r.code == 0, r.err
    d = json.loads(r.out)
    assert d["steps"] == len(ds) and d["format"] == "minari"


@pytest.mark.parametrize("dsid", list(mh.BUILDERS))
def test_chunked_reader_equals_whole_read(root, dsid):
    ds = read_dataset(dsid)
    with open_dataset(dsid) as rd:
        assert len(rd) == len(ds) and rd.obs_dim == ds.obs_dim and rd.act_dim == ds.act_dim
        np.testing.assert_array_equal(rd.episode_ends, ds.episode_ends)
        assert sorted(rd.infos_keys) == sorted(ds.infos)
        fields = ("observations", "next_observations", "actions", "rewards", "terminals",
                  "timeouts", *[f"infos/{k}" for k in rd.infos_keys])
        parts = list(rd.chunks(fields, chunk=7))  # chunks cross episode ends
        assert parts[0][:2] == (0, 7) and parts[-1][1] == len(ds)
        for f in fields:
            got = np.concatenate([p[2][f] for p in parts])
            want = ds.infos[f[6:]] if f.startswith("infos/") else getattr(ds, f)
            assert got.dtype == want.dtype, f
            np.testing.assert_array_equal(got, want, err_msg=f)


def test_pool_of_a_dataset_given_by_id(root, cli, tmp_path):
    """issue 12: `oprl pool ID` failed with an internal FileNotFoundError (relabel ID worked)."""
    r = cli("pool", mh.POINTMAZE, "--length", "10", "--snippets", "8", "--pairs", "10",
            "--heldout", "2", "--json")
    assert r.code == 0, r.err
    out = json.loads(r.out)["output"]
    assert out == str(tmp_path / "umaze-v2.pool.h5")  # beside us, named after the id
    from oprl_cli.formats.pool import read_pool
    from oprl_cli.reward.pool import check_pool_dataset

    pool = read_pool(out)
    assert pool.dataset == mh.POINTMAZE
    check_pool_dataset(pool, read_dataset(mh.POINTMAZE))
    # the rest of the pipeline finds the dataset through the pool's id
    r = cli("query", out, "--acq", "random", "-n", "2", "--json")
    assert r.code == 0, r.err
    r = cli("relabel", mh.POINTMAZE, "--reward", "zero", "--json")
    assert r.code == 0, r.err
    assert json.loads(r.out)["output"] == str(tmp_path / "umaze-v2.relabeled")


def _train(cli, dsid, tmp_path, name):
    pol = tmp_path / f"{name}.policy.h5"
    r = cli("train-policy", dsid, "--algo", "bc", "--steps", "5", "-o", str(pol))
    assert r.code == 0, r.err
    return pol


def test_eval_falls_back_to_env_spec_without_eval_env_spec(root, cli, tmp_path):
    """issue 12: a dataset with only `env_spec` (no eval_env_spec) is evaluated in that env,
    for that spec's max_episode_steps (Minari's convention), instead of refusing."""
    pol = _train(cli, mh.HALFCHEETAH, tmp_path, "hc")
    r = cli("eval", str(pol), "--episodes", "1", "--json", "-o", str(tmp_path / "hc.eval.h5"))
    assert r.code == 0, r.err
    from oprl_cli.formats.eval_report import read_eval_report

    rep = read_eval_report(tmp_path / "hc.eval.h5")
    assert rep.env["id"] == "HalfCheetah-v5"
    assert rep.episode_steps == 40 and int(rep.lengths.max()) == 40  # the env_spec's limit
    # a Minari dataset recording no environment at all still refuses, with one line
    from oprl_cli.formats.common import Provenance
    from oprl_cli.formats.dataset import write_dataset
    from rl_fixtures import pendulum

    bare = write_dataset(pendulum(episodes=2, steps=10, with_env=False), tmp_path / "bare",
                         Provenance.make(seed=0))
    assert read_dataset(bare).meta["env_spec"] is None
    pol = _train(cli, str(bare), tmp_path, "bare")
    r = cli("eval", str(pol), "--episodes", "1", "-o", str(tmp_path / "bare.eval.h5"))
    assert r.code == 2 and "evaluation environment" in r.err
    assert len(r.err.strip().splitlines()) == 1


@pytest.mark.parametrize("dsid", [mh.POINTMAZE, mh.KITCHEN])
def test_eval_builds_the_hub_eval_env(root, cli, tmp_path, dsid):
    pol = _train(cli, dsid, tmp_path, "p")
    out = tmp_path / "p.eval.h5"
    r = cli("eval", str(pol), "--episodes", "1", "--max-steps", "15", "-o", str(out))
    assert r.code == 0, r.err
    from oprl_cli.formats.eval_report import read_eval_report

    rep = read_eval_report(out)
    assert rep.env["id"] == evaluation_env_spec(read_dataset(dsid).meta)["id"]
    assert int(rep.lengths.max()) == 15


def test_frankakitchen_builds_and_steps_under_new_mujoco():
    import mujoco

    from oprl_cli.envs import compat
    from oprl_cli.envs.make import make_env

    env = make_env({"id": "FrankaKitchen-v1", "max_episode_steps": 280,
                    "kwargs": {"tasks_to_complete": ["microwave", "kettle"]}})
    o, _ = env.reset(seed=0)
    assert o["observation"].shape == (59,) and set(o["achieved_goal"]) == {"microwave", "kettle"}
    for _ in range(5):
        o, r, term, trunc, info = env.step(env.action_space.sample())
    assert np.isfinite(o["observation"]).all() and "step_task_completions" in info
    # the fixed accessors agree with MuJoCo's own addresses on a hinge joint
    m, d = env.unwrapped.model, env.unwrapped.data
    j = next(i for i in range(m.njnt) if int(m.jnt_type[i]) == int(mujoco.mjtJoint.mjJNT_HINGE))
    name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
    np.testing.assert_array_equal(compat.get_joint_qpos(m, d, name),
                                  d.qpos[m.jnt_qposadr[j]:m.jnt_qposadr[j] + 1])
    compat.set_joint_qvel(m, d, name, 0.25)
    assert d.qvel[m.jnt_dofadr[j]] == 0.25
    if compat.joint_check_broken():  # mujoco >= 3.12: the unpatched accessor cannot run
        with pytest.raises(AssertionError):
            compat.ORIGINAL["get_joint_qpos"](m, d, name)
        from gymnasium_robotics.utils import mujoco_utils

        assert mujoco_utils.get_joint_qpos is compat.get_joint_qpos


def test_output_named_by_minari_id_lands_in_the_local_root(root, cli, tmp_path, monkeypatch):
    local = tmp_path / "local-root"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(local))
    assert minari_id_output("myns/umaze-v0") == local / "myns" / "umaze-v0"
    assert minari_id_output("umaze-v0") is None and minari_id_output("a/b.h5") is None
    r = cli("collect", "maze2d-umaze", "--steps", "300", "-o", "myns/umaze-v0", "--json")
    assert r.code == 0, r.err
    assert json.loads(r.out)["output"] == str(local / "myns" / "umaze-v0")
    assert not (tmp_path / "myns").exists()
    minari = _minari()
    assert "myns/umaze-v0" in minari.list_local_datasets()
    m = minari.load_dataset("myns/umaze-v0")
    assert m.total_steps == 300
    # relabel by id into another id; Minari sees the new rewards
    r = cli("relabel", "myns/umaze-v0", "--reward", "zero", "-o", "myns/umaze-zero-v0")
    assert r.code == 0, r.err
    assert r.out.strip() == str(local / "myns" / "umaze-zero-v0")
    assert set(minari.list_local_datasets()) >= {"myns/umaze-v0", "myns/umaze-zero-v0"}
    z = minari.load_dataset("myns/umaze-zero-v0")
    assert z.total_steps == 300
    assert all((ep.rewards == 0).all() for ep in z.iterate_episodes())
    assert not all((ep.rewards == 0).all() for ep in m.iterate_episodes())
    # an existing id is not overwritten without --force
    r = cli("relabel", "myns/umaze-v0", "--reward", "zero", "-o", "myns/umaze-zero-v0")
    assert r.code == 2 and "already exists" in r.err


@pytest.mark.parametrize("dsid", [mh.POINTMAZE, mh.KITCHEN])
def test_relabel_of_a_hub_dataset_keeps_its_layout(root, cli, tmp_path, dsid):
    out = tmp_path / "relabelled"
    r = cli("relabel", dsid, "--reward", "random", "-o", str(out))
    assert r.code == 0, r.err
    a, b = read_dataset(dsid), read_dataset(out)
    np.testing.assert_array_equal(a.observations, b.observations)
    assert not np.array_equal(a.rewards, b.rewards)
    mds = _minari().MinariDataset(str(out / "data"))
    ep = next(iter(mds.iterate_episodes()))
    assert isinstance(ep.observations, dict)  # the dict layout (and kitchen's nesting) is kept
    if dsid == mh.KITCHEN:
        assert isinstance(ep.observations["achieved_goal"], dict)
    np.testing.assert_allclose(ep.rewards, b.rewards[: len(ep.rewards)], rtol=1e-6)
    assert b.meta["eval_env_spec"]["id"] == a.meta["eval_env_spec"]["id"]
