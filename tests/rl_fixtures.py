"""Tiny datasets with known answers for the policy-learning tests (not a test module)."""

from __future__ import annotations

import numpy as np

from oprl_cli.formats.dataset_type import Dataset

BOX1 = {"type": "box", "shape": [1], "low": [-1.0], "high": [1.0]}


def bandit(T: int = 2000, astar: float = 0.5, seed: int = 0, obs_dim: int = 2,
           scale: float = 1.0, low: float = -1.0, high: float = 1.0) -> Dataset:
    """One-step episodes; behaviour a ~ U(low, high) (the action space stays [-1, 1]); reward
    -scale * (a - astar)^2."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(T, obs_dim)).astype(np.float32)
    a = rng.uniform(low, high, (T, 1)).astype(np.float32)
    r = (-scale * (a[:, 0] - astar) ** 2).astype(np.float32)
    return Dataset(obs, a, r, np.ones(T, bool), np.zeros(T, bool), obs.copy(), {},
                   {"name": "bandit", "action_space": BOX1})


def behaviour_mean(T: int = 3000, seed: int = 0) -> Dataset:
    """Behaviour a = clip(0.5 x0 + N(0, 0.3)); its mean action is 0.5 x0 for |x0| < ~1."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1, 1, (T, 2)).astype(np.float32)
    a = np.clip(0.5 * obs[:, :1] + rng.normal(0, 0.3, (T, 1)), -1, 1).astype(np.float32)
    return Dataset(obs, a, np.zeros(T, np.float32), np.ones(T, bool), np.zeros(T, bool),
                   obs.copy(), {}, {"name": "bc-mean", "action_space": BOX1})


def chain(episodes: int = 300, n: int = 5, length: int = 10, p_right: float = 0.3,
          seed: int = 0) -> Dataset:
    """A chain of n states (one-hot), actions 0 = left, 1 = right; reward 1 for arriving at
    (or staying in) the right end. Behaviour mostly goes left; the optimal action is right
    everywhere and the value grows towards the right end."""
    rng = np.random.default_rng(seed)
    eye = np.eye(n, dtype=np.float32)
    O, A, R, N, TO = [], [], [], [], []
    for _ in range(episodes):
        s = int(rng.integers(n))
        for t in range(length):
            a = int(rng.random() < p_right)
            s2 = min(s + 1, n - 1) if a == 1 else max(s - 1, 0)
            O.append(eye[s])
            A.append(a)
            R.append(1.0 if s2 == n - 1 else 0.0)
            N.append(eye[s2])
            TO.append(t == length - 1)
            s = s2
    T = len(O)
    return Dataset(np.stack(O), np.asarray(A, np.int64), np.asarray(R, np.float32),
                   np.zeros(T, bool), np.asarray(TO), np.stack(N), {},
                   {"name": "chain", "action_space": {"type": "discrete", "n": 2}})


def pendulum(episodes: int = 6, steps: int = 30, seed: int = 0, with_env: bool = True) -> Dataset:
    """Random-action Pendulum-v1 data whose metadata names Pendulum-v1 as the eval env."""
    import gymnasium as gym

    env = gym.make("Pendulum-v1", max_episode_steps=steps)
    rng = np.random.default_rng(seed)
    O, A, R, N, TE, TO = [], [], [], [], [], []
    for ep in range(episodes):
        o, _ = env.reset(seed=seed * 1000 + ep)
        for t in range(steps):
            a = rng.uniform(-2, 2, 1).astype(np.float32)
            o2, r, te, tr, _ = env.step(a)
            O.append(o)
            A.append(a)
            R.append(r)
            N.append(o2)
            TE.append(bool(te))
            TO.append(bool(tr) or t == steps - 1)
            o = o2
    env.close()
    spec = {"id": "Pendulum-v1", "entry_point": "gymnasium.envs.classic_control.pendulum:PendulumEnv",
            "kwargs": {}, "max_episode_steps": steps}
    meta = {"name": "pendulum-random", "task": "pendulum",
            "action_space": {"type": "box", "shape": [1], "low": [-2.0], "high": [2.0]},
            "observation_space": {"type": "box", "shape": [3]},
            "description": "test data", "gt_reward": "env",
            "reward": {"source": "ground-truth", "name": "env"}}
    if with_env:
        meta.update({"env_spec": spec, "eval_env_spec": spec, "eval_episode_steps": steps})
    return Dataset(np.asarray(O, np.float32), np.asarray(A, np.float32), np.asarray(R, np.float32),
                   np.asarray(TE), np.asarray(TO), np.asarray(N, np.float32),
                   {"step": np.tile(np.arange(steps), episodes).astype(np.int64)}, meta)
