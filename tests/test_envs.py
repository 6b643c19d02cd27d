"""Environments behind `oprl collect`: layouts, controller, fast steppers vs gymnasium, rewards."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from oprl_cli.collectors import collect
from oprl_cli.envs import quiet_import_robotics
from oprl_cli.envs.cartpole import CartPoleFreeEnv, cartpole_step, collect_cartpole
from oprl_cli.envs.maze import ShortestPaths, WaypointController, collect_maze, controller_episode
from oprl_cli.envs.mujoco_random import collect_mujoco
from oprl_cli.envs.make import make_env
from oprl_cli.envs.task_rewards import TASK_REWARDS, get_task_reward
from oprl_cli.envs.tasks import (CARTPOLE_ID, MAZES, MUJOCO_TASKS, cell_xy, maze_eval_env_spec,
                                 xy_cell)
from oprl_cli.errors import OprlError

quiet_import_robotics()


# ---- layouts and grid maths ------------------------------------------------------------------

@pytest.mark.parametrize("name,gym_map,goal", [
    ("maze2d-umaze", "U_MAZE", (1, 1)), ("maze2d-medium", "MEDIUM_MAZE", (6, 6)),
    ("maze2d-large", "LARGE_MAZE", (7, 9)), ("maze2d-open", "OPEN", (2, 3))])
def test_layouts_match_gymnasium_robotics(name, gym_map, goal):
    from gymnasium_robotics.envs.maze import maps

    m = MAZES[name]
    walls = [[1 if ch == "#" else 0 for ch in row] for row in m.layout]
    assert walls == getattr(maps, gym_map)
    assert m.goal_cell == goal
    assert m.maze_map()[goal[0]][goal[1]] == "g"
    assert all(v != "g" for row in m.maze_map(with_goal=False) for v in row)


def test_cell_centres_match_gymnasium_robotics():
    env = make_env(maze_eval_env_spec(MAZES["maze2d-large"]))
    mz = env.unwrapped.maze
    layout = MAZES["maze2d-large"].layout
    for r, c in MAZES["maze2d-large"].free_cells():
        x, y = cell_xy(layout, r, c)
        assert np.allclose(mz.cell_rowcol_to_xy(np.array([r, c])), (x, y))
        assert xy_cell(layout, x + 0.49, y - 0.49) == (r, c)
        assert tuple(mz.cell_xy_to_rowcol(np.array([x, y]))) == (r, c)
    env.close()


def test_shortest_paths_are_shortest_and_connected():
    layout = MAZES["maze2d-medium"].layout
    sp = ShortestPaths(layout)
    for a in sp.cells[::3]:
        for b in sp.cells:
            p = sp.path(a, b)
            assert len(p) == sp.dist[b][a]
            prev = a
            for c in p:
                assert c in sp.free and abs(c[0] - prev[0]) + abs(c[1] - prev[1]) == 1
                prev = c
            assert (p[-1] if p else a) == b
    # U-maze: bottom-left to the goal goes round the U
    u = ShortestPaths(MAZES["maze2d-umaze"].layout)
    assert u.path((3, 1), (1, 1)) == [(3, 2), (3, 3), (2, 3), (1, 3), (1, 2), (1, 1)]
    with pytest.raises(OprlError):
        u.path((3, 1), (0, 0))


def test_controller_waypoints_jittered_except_the_last():
    layout = MAZES["maze2d-umaze"].layout
    ctl = WaypointController(layout, np.random.default_rng(0))
    sx, sy = cell_xy(layout, 3, 1)
    tx, ty = cell_xy(layout, 1, 1)
    ctl.set_target(sx, sy, tx + 0.05, ty)
    assert len(ctl.waypoints) == 6
    assert ctl.waypoints[-1] == (tx + 0.05, ty)
    for (r, c), (wx, wy) in zip([(3, 2), (3, 3), (2, 3), (1, 3), (1, 2)], ctl.waypoints[:-1]):
        cx, cy = cell_xy(layout, r, c)
        assert abs(wx - cx) <= 0.2 and abs(wy - cy) <= 0.2 and (wx, wy) != (cx, cy)
    # saturating PD action toward the first waypoint
    ax, ay = ctl.act(sx, sy, 0.0, 0.0)
    assert ax == 1.0 and -1.0 <= ay <= 1.0


# ---- PointMaze fast stepper ------------------------------------------------------------------

@pytest.mark.parametrize("noise", [0.0, 1.0])
def test_fast_maze_stepper_equals_env_step(noise):
    """Replaying the stored float32 actions through env.step reproduces the data bit for bit
    (noise 1.0 bumps the ball into walls, exercising contacts)."""
    ds = collect_maze(MAZES["maze2d-medium"], 1500, seed=1, noise=noise)
    env = make_env(ds.meta["env_spec"])
    env.reset(seed=0)
    env.unwrapped.point_env.set_state(ds.infos["qpos"][0], ds.infos["qvel"][0])
    for t in range(len(ds)):
        o = env.step(ds.actions[t])[0]["observation"]
        assert np.array_equal(o.astype(np.float32), ds.next_observations[t]), t
        if t + 1 < len(ds):
            assert np.array_equal(o, np.concatenate([ds.infos["qpos"][t + 1],
                                                     ds.infos["qvel"][t + 1]])), t
    env.close()


def test_controller_reaches_targets_in_a_tiny_run():
    ds = collect_maze(MAZES["maze2d-umaze"], 3000, seed=0)
    col = ds.meta["collection"]
    assert col["targets_reached"] >= 10 and col["target_timeouts"] == 0
    tg = ds.infos["target"]
    change = np.flatnonzero(np.any(tg[1:] != tg[:-1], axis=1)) + 1
    assert len(change) == col["targets_reached"]
    # every new target was drawn when the ball was within 0.1 of the old one
    d = np.linalg.norm(ds.infos["qpos"][change] - tg[change - 1], axis=1)
    assert d.max() < 0.1
    # the ball never entered a wall cell
    layout = MAZES["maze2d-umaze"].layout
    for x, y in ds.infos["qpos"][::7]:
        r, c = xy_cell(layout, x, y)
        assert layout[r][c] != "#"


@pytest.mark.parametrize("name", ["maze2d-umaze", "maze2d-medium"])
def test_controller_solves_the_evaluation_env(name):
    m = MAZES[name]
    env = make_env(maze_eval_env_spec(m))
    paths = ShortestPaths(m.layout)
    for seed in range(3):
        res = controller_episode(env, seed, layout=m.layout, paths=paths)
        assert res["success"], res
        assert res["steps"] == m.eval_steps
        assert res["return"] > m.ref_min_score
    env.close()


# ---- MuJoCo fast stepper ---------------------------------------------------------------------

@pytest.mark.parametrize("name,steps", [("hopper-random", 600), ("halfcheetah-random", 1200)])
def test_fast_mujoco_equals_env_step(name, steps):
    ds = collect_mujoco(MUJOCO_TASKS[name], steps, seed=2)
    env = make_env(ds.meta["env_spec"])
    u = env.unwrapped
    n = 0
    for s, e in ds.episodes():
        env.reset(seed=0)
        u.set_state(ds.infos["qpos"][s], ds.infos["qvel"][s])
        assert np.array_equal(u._get_obs().astype(np.float32), ds.observations[s])
        for t in range(s, e):
            o, r, term, trunc, _ = env.step(ds.actions[t])
            assert np.array_equal(o.astype(np.float32), ds.next_observations[t]), t
            assert np.float32(r) == ds.rewards[t], t
            assert term == ds.terminals[t], t
            n += 1
        assert ds.terminals[e - 1] or ds.timeouts[e - 1]
        assert ds.terminals[e - 1] or trunc or e == len(ds)
    assert n == steps
    if name == "hopper-random":
        assert ds.terminals.sum() >= 5
    else:
        assert not ds.terminals.any() and ds.timeouts[999]
    env.close()


# ---- CartPole --------------------------------------------------------------------------------

def _gym_free_cartpole():
    from gymnasium.envs.classic_control.cartpole import CartPoleEnv

    env = CartPoleEnv()
    env.x_threshold = math.inf
    env.theta_threshold_radians = math.inf
    return env


def test_vectorised_cartpole_equals_gymnasium():
    rng = np.random.default_rng(0)
    N, T = 20, 200
    s0 = rng.uniform(-0.05, 0.05, (N, 4))
    acts = rng.integers(0, 2, (N, T))
    S = [s0]
    for t in range(T):
        S.append(cartpole_step(S[-1], acts[:, t]))
    S = np.stack(S, 1)
    ref = _gym_free_cartpole()
    for i in range(N):
        ref.reset(seed=0)
        ref.state = s0[i].copy()
        for t in range(T):
            o, r, term, trunc, _ = ref.step(int(acts[i, t]))
            assert np.array_equal(ref.state, S[i, t + 1]), (i, t)
            assert not term
    assert np.abs(S[:, :, 2]).max() > math.pi / 2  # the pole falls below the track


def test_wrapped_cartpole_free_is_the_same_run_with_theta_wrapped():
    raw = collect("cartpole-free", steps=2000, seed=3)
    wr = collect("cartpole-free-wrapped", steps=2000, seed=3)
    assert np.abs(raw.observations[:, 2]).max() > 2 * math.pi  # the pole swings round
    for a, b in ((raw.observations, wr.observations), (raw.next_observations,
                                                      wr.next_observations)):
        assert np.array_equal(a[:, [0, 1, 3]], b[:, [0, 1, 3]])
        assert np.all((b[:, 2] >= -math.pi) & (b[:, 2] <= math.pi))
        d = (a[:, 2].astype(np.float64) - b[:, 2]) / (2 * math.pi)
        assert np.allclose(d, np.round(d), atol=1e-4)  # theta differs by whole turns only
    assert np.array_equal(raw.rewards, wr.rewards)  # balance wraps the angle itself
    assert wr.meta["name"] == "cartpole-free-wrapped"
    assert wr.meta["env_spec"]["kwargs"]["angle"] == "wrapped"
    # the recorded env wraps too, and keeps the angle when evaluation overrides the task
    env = make_env(wr.meta["eval_env_spec"], task="cartpole-windmill-ccw")
    env.reset(seed=0)
    for _ in range(200):
        o = env.step(1)[0]
        assert -math.pi <= o[2] <= math.pi
    assert abs(env.unwrapped.state[2]) > math.pi  # the simulation keeps the raw angle
    with pytest.raises(OprlError, match="angle"):
        CartPoleFreeEnv(angle="degrees")


def test_registered_cartpole_free_env():
    env = gym.make(CARTPOLE_ID, task="cartpole-windmill-cw")
    ref = _gym_free_cartpole()
    obs, _ = env.reset(seed=5)
    ref.reset(seed=5)
    assert np.array_equal(obs, np.array(ref.state, np.float32))  # same initial-state draw
    rng = np.random.default_rng(1)
    fn = get_task_reward("cartpole-windmill-cw")
    steps = 0
    while True:
        a = int(rng.integers(2))
        o2, r, term, trunc, _ = env.step(a)
        ro = ref.step(a)[0]
        assert np.array_equal(o2, ro)
        assert r == fn(obs[None], np.array([a]), o2[None])[0]
        assert not term
        obs = o2
        steps += 1
        if trunc:
            break
    assert steps == 200
    frame = env.unwrapped.render()  # render_mode None: nothing
    assert frame is None
    env.close()
    e2 = CartPoleFreeEnv(render_mode="rgb_array")
    e2.reset(seed=0)
    assert e2.render().shape == (200, 300, 3)
    with pytest.raises(OprlError):
        CartPoleFreeEnv(task="nope")


def test_cartpole_counts_match_the_paper():
    """Steps out of 200 in the random data (paper, Offline Data row: balance 23.07 (SE 0.37),
    windmill CW 71.39 (2.01), CCW 72.12 (2.06)). Balance as the paper counted it is
    'cartpole-alive' (CartPole-v1's own 12-degree test)."""
    ds = collect_cartpole(seed=0)
    assert len(ds) == 200_000 and ds.num_episodes == 1000
    paper = {"cartpole-alive": (23.07, 0.37), "cartpole-windmill-cw": (71.39, 2.01),
             "cartpole-windmill-ccw": (72.12, 2.06)}
    for name, (mean, se) in paper.items():
        r = get_task_reward(name)(ds.observations, ds.actions, ds.observations, ds.meta)
        per = r.reshape(1000, 200).sum(1)
        ours_se = per.std() / math.sqrt(1000)
        assert abs(per.mean() - mean) < 3 * math.hypot(se, ours_se), (name, per.mean())
    bal = ds.rewards.reshape(1000, 200).sum(1).mean()
    assert 35 < bal < 55  # the 24-degree wrapped definition counts more


# ---- task rewards on hand-made states -------------------------------------------------------

def test_cartpole_task_rewards_by_hand():
    d = math.radians(1)
    states = np.array([
        [0.0, 0.0, 0.0, 0.0],             # upright, still
        [0.0, 0.0, 2 * math.pi + 0.1, 1.0],  # swung round once, upright again, turning cw
        [0.0, 0.0, 23.9 * d, -1.0],       # within 24 degrees, turning ccw
        [0.0, 0.0, 24.1 * d, 1.0],        # beyond 24 degrees
        [2.5, 0.0, 0.0, 1.0],             # out of view
        [-2.39, 0.0, -11.9 * d, -3.0],    # edge of view, within 12 degrees
        [0.0, 0.0, 12.1 * d, 0.0],        # beyond 12 degrees
    ], np.float32)
    acts = np.zeros(len(states), np.int64)
    r = {k: TASK_REWARDS[k](states, acts, states).tolist() for k in TASK_REWARDS
         if k.startswith("cartpole")}
    assert r["cartpole-balance"] == [1, 1, 1, 0, 0, 1, 1]
    assert r["cartpole-alive"] == [1, 0, 0, 0, 0, 1, 0]
    assert r["cartpole-windmill-cw"] == [0, 1, 0, 1, 0, 0, 0]
    assert r["cartpole-windmill-ccw"] == [0, 0, 1, 0, 0, 1, 0]
    # rewards score the state after the step
    assert TASK_REWARDS["cartpole-balance"](states[4:5], acts[:1], states[:1]).tolist() == [1]


def test_maze_task_rewards_by_hand():
    meta = {"goal": [1.0, -2.0]}
    nxt = np.array([[1.0, -2.0, 0, 0], [2.0, -2.0, 0, 0], [1.0, -1.5, 0, 0], [1.0, -1.49, 0, 0]],
                   np.float32)
    dense = get_task_reward("maze-dense")(nxt * 0, np.zeros((4, 2)), nxt, meta)
    assert dense.dtype == np.float32
    assert np.allclose(dense, [1.0, math.exp(-1), math.exp(-0.5), math.exp(-0.51)])
    sparse = get_task_reward("maze-sparse")(nxt, np.zeros((4, 2)), nxt, meta)
    assert sparse.tolist() == [1, 0, 1, 0]
    with pytest.raises(OprlError, match="goal"):
        get_task_reward("maze-dense")(nxt, np.zeros((4, 2)), nxt, {})


def test_unknown_task_reward_lists_the_names():
    with pytest.raises(OprlError) as e:
        get_task_reward("maze-fancy")
    assert "maze-dense" in str(e.value) and "cartpole-windmill-ccw" in str(e.value)


# ---- make_env and quiet imports --------------------------------------------------------------

def test_make_env_builds_the_evaluation_maze():
    m = MAZES["maze2d-umaze"]
    env = make_env(maze_eval_env_spec(m))
    assert env.spec.max_episode_steps == 300
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        assert np.abs(obs["desired_goal"] - np.array(m.goal)).max() <= 0.25
    env.close()
    env = make_env({"id": CARTPOLE_ID}, task="cartpole-windmill-ccw")
    assert env.unwrapped.task == "cartpole-windmill-ccw"
    with pytest.raises(OprlError):
        make_env({"id": "NoSuchEnv-v9"})
    with pytest.raises(OprlError):
        make_env(None)


def test_maze_envs_leave_no_xml_in_the_temp_folder(tmp_path, monkeypatch):
    # gymnasium-robotics 1.4.2 writes each maze's XML beside its TemporaryDirectory, so the
    # file outlived it (one per env built); oprl's env builders delete it once it is loaded
    import tempfile
    from types import SimpleNamespace

    from oprl_cli.envs.compat import drop_maze_xml

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    envs = [make_env(maze_eval_env_spec(MAZES["maze2d-umaze"])),
            make_env({"id": "PointMaze_Medium-v3"}, render_mode="rgb_array"),
            make_env(None, "PointMaze_Open-v3"),
            make_env(env_id="PointMaze_UMaze-v3", max_episode_steps=40)]
    for env in envs:
        assert env.unwrapped.tmp_xml_file_path.startswith(str(tmp_path))  # built in tmp_path
        env.reset(seed=0)
        _, r, *_ = env.step(env.action_space.sample())  # the loaded model still runs
        assert np.isfinite(r)
    assert envs[1].render().shape[-1] == 3
    assert envs[3].spec.max_episode_steps == 40  # an id's time limit replaced
    for env in envs:
        env.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    # only the recorded maze file directly in the temp folder is removed
    keep = tmp_path / "sub"
    keep.mkdir()
    other = keep / "ant_maze1.xml"
    mine = tmp_path / "ant_maze2.xml"
    for f in (other, mine):
        f.write_text("<mujoco/>")
    assert drop_maze_xml(SimpleNamespace(unwrapped=SimpleNamespace(tmp_xml_file_path=str(other))))
    drop_maze_xml(SimpleNamespace(tmp_xml_file_path=str(mine)))
    drop_maze_xml(SimpleNamespace())  # not a maze: untouched
    assert other.exists() and not mine.exists()


def test_minari_maze_datasets_leave_no_xml_in_the_temp_folder(tmp_path, monkeypatch):
    # Minari's create_dataset_from_buffers builds the env and the eval env from their specs
    # itself (two maze XMLs per dataset written); the writer runs it in a private temp folder
    import tempfile

    from oprl_cli import api
    from oprl_cli.paths import maze_xml_sandbox
    from oprl_cli.formats.dataset import read_dataset

    temp = tmp_path / "temp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    out = tmp_path / "umaze"
    api.collect("maze2d-umaze", out, steps=600)
    assert sorted(p.name for p in temp.iterdir()) == []  # nothing left, maze XML or folder
    assert len(read_dataset(out)) == 600
    assert tempfile.tempdir == str(temp)  # restored
    # the sandbox restores tempfile's folder on an error too, and removes its own
    with pytest.raises(RuntimeError):
        with maze_xml_sandbox() as d:
            assert tempfile.gettempdir() == d and d.startswith(str(temp))
            (Path(d) / "ant_maze9.xml").write_text("<mujoco/>")
            raise RuntimeError("boom")
    assert tempfile.tempdir == str(temp) and not Path(d).exists()


def test_imports_are_quiet(tmp_path):
    code = ("from oprl_cli.envs import quiet_import_robotics; quiet_import_robotics(); "
            "from oprl_cli.envs.make import make_env; "
            "make_env({'id': 'HalfCheetah-v5'}).reset(seed=0); "
            "make_env({'id': 'PointMaze_UMaze-v3'}).reset(seed=0)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       cwd=tmp_path, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stderr == "" and p.stdout == ""
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
