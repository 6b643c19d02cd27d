"""`oprl collect NAME` and the collect() API: every name, formats, determinism, bad input."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from oprl_cli.collectors import COLLECTORS, collect
from oprl_cli.envs.compat import drop_maze_xml
from oprl_cli.envs.tasks import MAZES, MUJOCO_TASKS
from oprl_cli.errors import OprlError
from oprl_cli.formats.dataset import read_dataset

SMALL = {"maze2d-umaze": 3000, "maze2d-medium": 2000, "maze2d-large": 2000, "maze2d-open": 1000,
         "halfcheetah-random": 2500, "hopper-random": 1500, "cartpole-free": 2000,
         "cartpole-free-wrapped": 2000}
ARRAYS = ("observations", "next_observations", "actions", "rewards", "terminals", "timeouts")


def _minari():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import minari
    return minari


def test_every_name_has_a_small_size():
    assert set(SMALL) == set(COLLECTORS)


@pytest.mark.parametrize("name", list(SMALL))
def test_collect_every_name_through_the_cli(cli, tmp_path, name):
    out = tmp_path / name
    r = cli("collect", name, "--steps", SMALL[name], "--seed", 1, "-o", out)
    assert r.code == 0, r.err
    assert r.out == f"{out}\n"
    # Minari loads it and recovers both environments
    mds = _minari().MinariDataset(str(out / "data"))
    assert mds.total_steps == SMALL[name]
    for ev in (False, True):
        env = drop_maze_xml(mds.recover_environment(eval_env=ev))  # (no maze XML left behind)
        env.reset(seed=0)
        env.close()
    # oprl reads it back
    ds = read_dataset(out)
    n = SMALL[name]
    info = COLLECTORS[name]
    assert len(ds) == n and ds.next_observations.shape == ds.observations.shape
    m = ds.meta
    assert m["task"] == name and m["gt_reward"] == info.gt_reward
    assert m["eval_episode_steps"] == info.eval_episode_steps
    assert m["eval_env_spec"]["max_episode_steps"] == info.eval_episode_steps
    assert ds.provenance.get("seed") == 1 and "collect" in ds.provenance.get("command", "")
    lens = ds.episode_ends - ds.episode_starts
    if info.family == "maze":
        mz = MAZES[name]
        assert ds.observations.shape == (n, 4) and ds.actions.shape == (n, 2)
        assert m["maze_map"] == list(mz.layout) and m["goal"] == list(mz.goal)
        assert (m["ref_min_score"], m["ref_max_score"]) == (mz.ref_min_score, mz.ref_max_score)
        assert m["eval_env_spec"]["kwargs"]["reset_target"] is False
        assert m["eval_env_spec"]["kwargs"]["continuing_task"] is True
        g = mz.goal_cell
        assert m["eval_env_spec"]["kwargs"]["maze_map"][g[0]][g[1]] == "g"
        assert set(ds.infos) == {"qpos", "qvel", "target"}
        assert not ds.terminals.any()
        assert (lens[:-1] == mz.eval_steps).all() and lens[-1] <= mz.eval_steps
        # one long run: next observations continue across the episode cuts
        assert np.array_equal(ds.next_observations[:-1], ds.observations[1:])
        d = np.linalg.norm(ds.next_observations[:, :2] - np.array(mz.goal, np.float32), axis=1)
        assert np.allclose(ds.rewards, np.exp(-d), atol=1e-6)
        assert np.array_equal(ds.infos["qpos"].astype(np.float32), ds.observations[:, :2])
    elif info.family == "mujoco":
        t = MUJOCO_TASKS[name]
        assert m["eval_env_spec"]["id"] == t.gym_id
        assert (m["ref_min_score"], m["ref_max_score"]) == (t.ref_min_score, t.ref_max_score)
        assert set(ds.infos) == {"qpos", "qvel"}
        assert lens.max() <= 1000
        if name == "hopper-random":
            assert ds.terminals.sum() >= ds.num_episodes - 1 and ds.observations.shape[1] == 11
        else:
            assert lens.tolist() == [1000, 1000, 500] and not ds.terminals.any()
            assert ds.observations.shape == (n, 17) and ds.actions.shape == (n, 6)
        assert np.abs(ds.actions).max() <= 1.0
    else:
        assert ds.discrete and ds.actions.shape == (n,) and ds.act_dim == 2
        assert (lens == 200).all() and not ds.terminals.any()
        assert m["eval_env_spec"]["id"] == "oprl/CartPoleFree-v0"
        from oprl_cli.envs.task_rewards import get_task_reward

        bal = get_task_reward("cartpole-balance")(ds.observations, ds.actions,
                                                  ds.next_observations)
        assert np.array_equal(ds.rewards, bal)


def test_hdf5_output_holds_the_same_data(cli, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b.h5"
    assert cli("collect", "maze2d-open", "--steps", 500, "-o", a).code == 0
    assert cli("collect", "maze2d-open", "--steps", 500, "-o", b).code == 0
    c = tmp_path / "c"
    r = cli("collect", "maze2d-open", "--steps", 500, "-o", c, "--format", "hdf5", "--json")
    assert r.code == 0 and json.loads(r.out)["format"] == "hdf5" and c.is_file()
    da, db, dc = read_dataset(a), read_dataset(b), read_dataset(c)
    assert (da.source_format, db.source_format, dc.source_format) == ("minari", "hdf5", "hdf5")
    for k in ARRAYS:
        assert np.array_equal(getattr(da, k), getattr(db, k)), k
        assert np.array_equal(getattr(db, k), getattr(dc, k)), k
    for k in da.infos:
        assert np.array_equal(da.infos[k], db.infos[k])
    assert db.meta["eval_env_spec"] == da.meta["eval_env_spec"]


def test_default_output_is_name_in_the_cwd(cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = cli("collect", "cartpole-free", "--steps", 400)
    assert r.code == 0 and r.out == "cartpole-free\n"
    assert (tmp_path / "cartpole-free" / "data" / "metadata.json").is_file()
    r = cli("collect", "cartpole-free", "--steps", 400)
    assert r.code == 2 and "--force" in r.err
    assert cli("collect", "cartpole-free", "--steps", 600, "--force").code == 0
    assert len(read_dataset(tmp_path / "cartpole-free")) == 600
    r = cli("collect", "cartpole-free", "--steps", 400, "--format", "hdf5")
    assert r.code == 0 and r.out == "cartpole-free.h5\n"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


@pytest.mark.parametrize("name", ["maze2d-medium", "hopper-random", "cartpole-free"])
def test_same_seed_same_bytes(name):
    n = {"maze2d-medium": 1500, "hopper-random": 800, "cartpole-free": 1000}[name]
    kw = {"noise": 0.5} if name.startswith("maze") else {}
    a, b = collect(name, n, seed=7, **kw), collect(name, n, seed=7, **kw)
    c = collect(name, n, seed=8, **kw)
    for k in ARRAYS:
        assert getattr(a, k).tobytes() == getattr(b, k).tobytes(), k
    for k in a.infos:
        assert a.infos[k].tobytes() == b.infos[k].tobytes(), k
    assert a.observations.tobytes() != c.observations.tobytes()


def test_same_seed_same_data_through_the_cli(cli, tmp_path):
    for d in ("x", "y"):
        assert cli("collect", "maze2d-umaze", "--steps", 1000, "--seed", 3, "--noise", 0.3,
                   "-o", tmp_path / d).code == 0
    x, y = read_dataset(tmp_path / "x"), read_dataset(tmp_path / "y")
    for k in ARRAYS:
        assert getattr(x, k).tobytes() == getattr(y, k).tobytes(), k


def test_noise_changes_the_actions():
    a = collect("maze2d-umaze", 500, seed=0)
    b = collect("maze2d-umaze", 500, seed=0, noise=0.5)
    assert b.meta["collection"]["noise"] == 0.5
    assert not np.array_equal(a.actions, b.actions)
    assert np.abs(b.actions).max() <= 1.0


@pytest.mark.parametrize("args,needle", [
    (("bogus",), "unknown dataset name 'bogus'"),
    (("cartpole-free", "--steps", 250), "multiple of 200"),
    (("maze2d-umaze", "--steps", 0), "positive"),
    (("hopper-random", "--noise", 0.5), "only to the maze2d"),
    (("maze2d-umaze", "--noise", -1), "--noise"),
    (("maze2d-umaze", "--format", "csv"), "minari or hdf5"),
    (("maze2d-umaze", "--seed", -3), "--seed"),
])
def test_bad_input_is_one_line_exit_2(cli, tmp_path, args, needle):
    r = cli("collect", *args, "-o", tmp_path / "out")
    assert r.code == 2
    assert r.err.count("\n") == 1 and needle in r.err, r.err
    assert r.out == ""
    assert not (tmp_path / "out").exists()


def test_api_unknown_name():
    with pytest.raises(OprlError, match="maze2d-umaze"):
        collect("maze3d")
