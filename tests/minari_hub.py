"""Small Minari datasets laid out as the Minari hub ships them (no download possible here).

Each builder writes, with Minari's own ``create_dataset_from_buffers``, a dataset whose id,
spaces, env specs, infos and metadata mimic one hub layout -- only the numbers are random:

* ``D4RL/pointmaze/umaze-v2``: Dict observations (``observation`` 4, ``achieved_goal`` 2,
  ``desired_goal`` 2), infos ``success`` / ``qpos`` / ``qvel`` / ``goal``, an ``env_spec``
  (PointMaze_UMaze-v3, a 1,000,000-step collection run) and an ``eval_env_spec`` (300 steps,
  fixed goal) with reference scores;
* ``mujoco/halfcheetah/random-v0``: Box observations (17) and actions (6), only an
  ``env_spec`` (HalfCheetah-v5) and so no reference scores (Minari writes them only with an
  eval env);
* ``D4RL/kitchen/complete-v2``: a nested Dict (``observation`` 59, ``achieved_goal`` and
  ``desired_goal`` dicts of per-task boxes, one with a space in its name), FrankaKitchen-v1
  specs (280 steps), a nested info group.
"""

from __future__ import annotations

import os
import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np

POINTMAZE = "D4RL/pointmaze/umaze-v2"
HALFCHEETAH = "mujoco/halfcheetah/random-v0"
KITCHEN = "D4RL/kitchen/complete-v2"
UMAZE_MAP = [[1, 1, 1, 1, 1], [1, "g", 0, 0, 1], [1, 1, 1, 0, 1], [1, 0, 0, 0, 1],
             [1, 1, 1, 1, 1]]
KITCHEN_TASKS = {"microwave": 1, "kettle": 7, "light switch": 2, "slide cabinet": 1}


@contextmanager
def minari_root(root: str | os.PathLike):
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield Path(root)
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def _box(n, low=-np.inf, high=np.inf):
    import gymnasium as gym

    return gym.spaces.Box(low, high, (n,), np.float64)


def _episode_lengths(episodes: int, steps: int, rng) -> list[int]:
    return [int(steps + rng.integers(-steps // 4, steps // 4 + 1)) for _ in range(episodes)]


def _write(dataset_id, buffers, env, eval_env, obs_space, act_space, **kw):
    import minari

    from oprl_cli.paths import maze_xml_sandbox  # Minari builds maze envs: no XML left

    with warnings.catch_warnings(), maze_xml_sandbox():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers(
            dataset_id, buffers, env=env, eval_env=eval_env, observation_space=obs_space,
            action_space=act_space, algorithm_name="QIteration", author="oprl tests",
            author_email="tests@example.org", code_permalink="https://example.org",
            description="hub-layout fixture", **kw)


def pointmaze_umaze(root, episodes: int = 4, steps: int = 60, seed: int = 0) -> str:
    import gymnasium as gym
    from gymnasium.envs.registration import EnvSpec
    from minari.data_collector import EpisodeBuffer

    entry = "gymnasium_robotics.envs.maze.point_maze:PointMazeEnv"
    kwargs = {"maze_map": UMAZE_MAP, "reward_type": "sparse", "continuing_task": True,
              "reset_target": False}
    env = EnvSpec("PointMaze_UMaze-v3", entry_point=entry, max_episode_steps=1_000_000,
                  kwargs=kwargs)
    eval_env = EnvSpec("PointMaze_UMaze-v3", entry_point=entry, max_episode_steps=300,
                       kwargs=kwargs)
    obs_space = gym.spaces.Dict({"observation": _box(4), "achieved_goal": _box(2),
                                 "desired_goal": _box(2)})
    act_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    rng = np.random.default_rng(seed)
    goal = np.array([-1.0, 1.0])
    bufs = []
    for i, n in enumerate(_episode_lengths(episodes, steps, rng)):
        xy = np.cumsum(rng.normal(0, 0.05, (n + 1, 2)), axis=0)
        v = rng.normal(0, 0.5, (n + 1, 2))
        obs = {"observation": np.concatenate([xy, v], 1), "achieved_goal": xy,
               "desired_goal": np.repeat(goal[None], n + 1, 0)}
        success = np.linalg.norm(xy - goal, axis=1) <= 0.45
        bufs.append(EpisodeBuffer(
            id=i, seed=i, observations=obs,
            actions=rng.uniform(-1, 1, (n, 2)).astype(np.float32),
            rewards=success[1:].astype(np.float64), terminations=np.zeros(n, bool),
            truncations=np.eye(n, dtype=bool)[-1],
            infos={"success": success, "qpos": xy, "qvel": v,
                   "goal": np.repeat(goal[None], n + 1, 0)}))
    _write(POINTMAZE, bufs, env, eval_env, obs_space, act_space, ref_min_score=23.85,
           ref_max_score=161.86)
    return POINTMAZE


def halfcheetah_random(root, episodes: int = 3, steps: int = 40, seed: int = 0,
                       max_episode_steps: int = 40) -> str:
    from gymnasium.envs.registration import EnvSpec
    from minari.data_collector import EpisodeBuffer

    env = EnvSpec("HalfCheetah-v5", entry_point="gymnasium.envs.mujoco.half_cheetah_v5:"
                  "HalfCheetahEnv", max_episode_steps=max_episode_steps, kwargs={})
    rng = np.random.default_rng(seed)
    bufs = []
    for i, n in enumerate(_episode_lengths(episodes, steps, rng)):
        bufs.append(EpisodeBuffer(
            id=i, seed=i, observations=rng.normal(0, 1, (n + 1, 17)),
            actions=rng.uniform(-1, 1, (n, 6)).astype(np.float32),
            rewards=rng.normal(0, 1, n), terminations=np.zeros(n, bool),
            truncations=np.eye(n, dtype=bool)[-1],
            infos={"x_position": rng.normal(0, 1, n + 1)}))
    import gymnasium as gym

    _write(HALFCHEETAH, bufs, env, None, gym.spaces.Box(-np.inf, np.inf, (17,), np.float64),
           gym.spaces.Box(-1.0, 1.0, (6,), np.float32))
    return HALFCHEETAH


def kitchen_complete(root, episodes: int = 3, steps: int = 30, seed: int = 0) -> str:
    import gymnasium as gym
    from gymnasium.envs.registration import EnvSpec
    from minari.data_collector import EpisodeBuffer

    from oprl_cli.envs.compat import fix_robotics_joint_types

    fix_robotics_joint_types()  # Minari makes the env from its spec while writing
    kwargs = {"tasks_to_complete": list(KITCHEN_TASKS)}
    spec = EnvSpec("FrankaKitchen-v1", entry_point="gymnasium_robotics.envs.franka_kitchen:"
                   "KitchenEnv", max_episode_steps=280, kwargs=kwargs)
    goals = gym.spaces.Dict({k: _box(n) for k, n in KITCHEN_TASKS.items()})
    obs_space = gym.spaces.Dict({"observation": _box(59), "achieved_goal": goals,
                                 "desired_goal": goals})
    act_space = gym.spaces.Box(-1.0, 1.0, (9,), np.float32)
    rng = np.random.default_rng(seed)
    bufs = []
    for i, n in enumerate(_episode_lengths(episodes, steps, rng)):
        obs = {"observation": rng.normal(0, 1, (n + 1, 59)),
               "achieved_goal": {k: rng.normal(0, 1, (n + 1, m)) for k, m in
                                 KITCHEN_TASKS.items()},
               "desired_goal": {k: np.ones((n + 1, m)) for k, m in KITCHEN_TASKS.items()}}
        done = i == 0  # the first episode completes every task
        bufs.append(EpisodeBuffer(
            id=i, seed=i, observations=obs,
            actions=rng.uniform(-1, 1, (n, 9)).astype(np.float32),
            rewards=np.sort(rng.integers(0, 5, n)).astype(np.float64),
            terminations=np.eye(n, dtype=bool)[-1] & done,
            truncations=np.eye(n, dtype=bool)[-1] & (not done),
            infos={"step_task_completions": {k: rng.random(n + 1) < 0.1
                                             for k in KITCHEN_TASKS}}))
    _write(KITCHEN, bufs, spec, spec, obs_space, act_space, ref_min_score=0.0,
           ref_max_score=4.0)
    return KITCHEN


BUILDERS = {POINTMAZE: pointmaze_umaze, HALFCHEETAH: halfcheetah_random,
            KITCHEN: kitchen_complete}
OBS_DIM = {POINTMAZE: 4, HALFCHEETAH: 17, KITCHEN: 59}
ACT_DIM = {POINTMAZE: 2, HALFCHEETAH: 6, KITCHEN: 9}


def build_hub(root: str | os.PathLike) -> Path:
    """All three layouts under ``root`` (set as MINARI_DATASETS_PATH while writing)."""
    with minari_root(root):
        for b in BUILDERS.values():
            b(root)
    return Path(root)
