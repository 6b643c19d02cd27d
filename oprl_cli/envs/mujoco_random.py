"""Random-policy MuJoCo locomotion data: ``halfcheetah-random`` and ``hopper-random``.

A uniform random policy over the action box, episodes of at most 1,000 steps; Hopper's episodes
end early when it becomes unhealthy (``terminals``), HalfCheetah's only at the time limit
(``timeouts``). Rewards are the environment's own (Gymnasium ``HalfCheetah-v5`` /
``Hopper-v5``, default settings). ``infos``: ``qpos`` and ``qvel`` before each step (float64),
enough to replay or re-render any snippet.

Speed: the env's MuJoCo model is stepped directly (``mj_step`` with the env's ``frame_skip``,
resets drawn like the env's ``reset_model``), and observations, rewards and terminations are
then computed from the stored states with the env's own formulas, vectorised. A test replays a
dataset through ``env.step`` and checks that it agrees.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from oprl_cli.envs.make import make_env
from oprl_cli.envs.tasks import MujocoTask, mujoco_env_spec
from oprl_cli.errors import OprlError
from oprl_cli.formats.dataset_type import Dataset


def _observations(hopper: bool, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    v = np.clip(qvel, -10, 10) if hopper else qvel
    return np.concatenate([qpos[:, 1:], v], axis=1)


def _healthy(u, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """Hopper-v5 ``is_healthy`` for many states at once."""
    lo, hi = u._healthy_state_range
    zlo, zhi = u._healthy_z_range
    alo, ahi = u._healthy_angle_range
    state = np.concatenate([qpos, qvel], axis=1)[:, 2:]
    ok_state = np.all((lo < state) & (state < hi), axis=1)
    z, ang = qpos[:, 1], qpos[:, 2]
    return ok_state & (zlo < z) & (z < zhi) & (alo < ang) & (ang < ahi)


def collect_mujoco(task: MujocoTask, steps: int, seed: int = 0,
                   progress: Callable[[int, int], None] | None = None):
    """``steps`` steps of uniformly random actions in the task's MuJoCo env (one long run of
    episodes, reset as the env resets); returns a ``Dataset`` with the env's own reward."""
    if steps <= 0:
        raise OprlError(f"--steps must be positive, got {steps}")
    env = make_env(mujoco_env_spec(task))
    u = env.unwrapped
    hopper = task.gym_id.startswith("Hopper")
    rng = np.random.default_rng(seed)
    low, high = u.action_space.low.astype(np.float64), u.action_space.high.astype(np.float64)
    actions = rng.uniform(low, high, size=(steps, u.model.nu)).astype(np.float32)
    run = _roll(u, task, actions, rng, hopper, progress)
    meta = mujoco_meta(task, env)
    env.close()
    obs = _observations(hopper, run.qpos_b, run.qvel_b).astype(np.float32)
    nxt = _observations(hopper, run.qpos_a, run.qvel_a).astype(np.float32)
    rewards = _env_rewards(u, hopper, run, actions)
    meta["collection"] = {"steps": steps, "seed": int(seed), "policy": "uniform random",
                          "episodes": run.episodes, "terminals": int(run.terminals.sum())}
    infos = {"qpos": run.qpos_b, "qvel": run.qvel_b}
    if progress is not None:
        progress(steps, steps)
    return Dataset(obs, actions, rewards.astype(np.float32), run.terminals, run.timeouts, nxt,
                   infos, meta)


@dataclass
class _Run:
    """MuJoCo states before (``_b``) and after (``_a``) every step, episode ends, episodes."""

    qpos_b: np.ndarray
    qvel_b: np.ndarray
    qpos_a: np.ndarray
    qvel_a: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    episodes: int


def _roll(u, task: MujocoTask, actions: np.ndarray, rng, hopper: bool, progress) -> _Run:
    """Step the env's model with ``actions`` as the env would (frame skip, its reset noise,
    Hopper's health check, the episode limit), without the env's Python overhead."""
    import mujoco  # lazy: MuJoCo is imported only to collect

    m, d = u.model, u.data
    steps = actions.shape[0]
    fs = int(u.frame_skip)
    noise = float(u._reset_noise_scale)
    init_qpos, init_qvel = u.init_qpos.copy(), u.init_qvel.copy()
    nq, nv = m.nq, m.nv
    qpos_b = np.empty((steps, nq))
    qvel_b = np.empty((steps, nv))
    qpos_a = np.empty((steps, nq))
    qvel_a = np.empty((steps, nv))
    terminals = np.zeros(steps, bool)
    timeouts = np.zeros(steps, bool)
    if hopper:
        lo, hi = u._healthy_state_range
        zlo, zhi = u._healthy_z_range
        alo, ahi = u._healthy_angle_range

    def reset():
        mujoco.mj_resetData(m, d)
        qp = init_qpos + rng.uniform(-noise, noise, size=nq)
        if hopper:  # Hopper-v5.reset_model
            qv = init_qvel + rng.uniform(-noise, noise, size=nv)
        else:       # HalfCheetah-v5.reset_model
            qv = init_qvel + noise * rng.standard_normal(nv)
        d.qpos[:] = qp
        d.qvel[:] = qv
        mujoco.mj_forward(m, d)

    mj_step = mujoco.mj_step
    ctrl = d.ctrl
    report = max(1, min(10_000, steps // 100))
    ep_t = 0
    reset()
    episodes = 1
    for t in range(steps):
        qpos_b[t] = d.qpos
        qvel_b[t] = d.qvel
        ctrl[:] = actions[t]
        mj_step(m, d, nstep=fs)
        qpos_a[t] = d.qpos
        qvel_a[t] = d.qvel
        ep_t += 1
        done = False
        if hopper:
            qp = d.qpos.tolist()
            z, ang = qp[1], qp[2]
            ok = zlo < z < zhi and alo < ang < ahi
            if ok:
                for v in qp[2:] + d.qvel.tolist():
                    if not (lo < v < hi):
                        ok = False
                        break
            if not ok:
                terminals[t] = done = True
        if not done and ep_t >= task.max_episode_steps:
            timeouts[t] = done = True
        if done and t + 1 < steps:
            reset()
            episodes += 1
            ep_t = 0
        if progress is not None and (t + 1) % report == 0:
            progress(t + 1, steps)
    if not terminals[-1]:
        timeouts[-1] = True
    return _Run(qpos_b, qvel_b, qpos_a, qvel_a, terminals, timeouts, episodes)


def _env_rewards(u, hopper: bool, run: _Run, actions: np.ndarray) -> np.ndarray:
    """The env's reward formulas, in the same order of operations."""
    x_velocity = (run.qpos_a[:, 0] - run.qpos_b[:, 0]) / u.dt
    forward = u._forward_reward_weight * x_velocity
    ctrl_cost = u._ctrl_cost_weight * np.sum(np.square(actions), axis=1)
    if hopper:
        healthy = _healthy(u, run.qpos_a, run.qvel_a)
        return (forward + healthy * u._healthy_reward) - ctrl_cost
    return forward - ctrl_cost


def mujoco_meta(task: MujocoTask, env) -> dict:
    spec = mujoco_env_spec(task)
    osp, asp = env.observation_space, env.action_space
    return {
        "name": task.name,
        "task": task.name,
        "gt_reward": "env",
        "reward": {"source": "ground-truth", "name": "env",
                   "description": f"{task.gym_id}'s own reward"},
        "env_spec": spec,
        "eval_env_spec": spec,
        "eval_episode_steps": task.max_episode_steps,
        "ref_min_score": task.ref_min_score,
        "ref_max_score": task.ref_max_score,
        "observation_space": {"type": "box", "shape": list(osp.shape),
                              "low": osp.low.tolist(), "high": osp.high.tolist()},
        "action_space": {"type": "box", "shape": list(asp.shape), "low": asp.low.tolist(),
                         "high": asp.high.tolist()},
        "algorithm_name": "uniform-random",
        "description": (f"{task.name}: {task.description}, episodes of at most "
                        f"{task.max_episode_steps} steps; rewards: the environment's"),
    }
