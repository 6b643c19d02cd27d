"""Synthetic datasets for the reward-loop tests (no simulator needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def synthetic_dataset(n_episodes: int = 40, mean_len: int = 250, obs_dim: int = 4,
                      seed: int = 0, goal=(1.0, 1.0)):
    """A point mass doing a smooth random walk; reward exp(-||(x, y) - goal||) of the next
    state, like maze2d's dense reward. Episodes of varying length (some shorter than 50)."""
    from oprl_cli.formats.dataset_type import Dataset

    rng = np.random.default_rng(seed)
    lens = np.maximum(5, rng.poisson(mean_len, n_episodes))
    lens[:3] = (10, 30, 49)  # too short for one 50-step snippet
    obs_l, nxt_l, act_l, term_l, tout_l = [], [], [], [], []
    for L in lens:
        pos = rng.uniform(-2, 2, 2)
        vel = np.zeros(2)
        o = np.zeros((L + 1, obs_dim), np.float32)
        a = np.zeros((L, 2), np.float32)
        for t in range(L + 1):
            o[t, :2], o[t, 2:4] = pos, vel
            if obs_dim > 4:
                o[t, 4:] = rng.normal(size=obs_dim - 4)
            if t < L:
                a[t] = np.clip(rng.normal(0, 0.7, 2) - 0.3 * pos, -1, 1)
                vel = 0.8 * vel + 0.1 * a[t]
                pos = np.clip(pos + vel, -3, 3)
        obs_l.append(o[:-1])
        nxt_l.append(o[1:])
        act_l.append(a)
        te = np.zeros(L, bool)
        tr = np.zeros(L, bool)
        tr[-1] = True
        term_l.append(te)
        tout_l.append(tr)
    obs = np.concatenate(obs_l)
    nxt = np.concatenate(nxt_l)
    g = np.asarray(goal, np.float64)
    rew = np.exp(-np.sqrt(((nxt[:, :2] - g) ** 2).sum(1))).astype(np.float32)
    meta = {"name": "synthetic-point", "task": "synthetic", "goal": list(goal),
            "gt_reward": "maze-dense",
            "observation_space": {"type": "box", "shape": [obs_dim]},
            "action_space": {"type": "box", "shape": [2]}}
    return Dataset(obs, np.concatenate(act_l), rew, np.concatenate(term_l),
                   np.concatenate(tout_l), nxt, {}, meta)


def write_synthetic(path: str | Path, **kw) -> Path:
    from oprl_cli.formats.common import Provenance
    from oprl_cli.formats.dataset import write_dataset

    ds = synthetic_dataset(**kw)
    write_dataset(ds, path, Provenance.make([], seed=kw.get("seed", 0)), fmt="hdf5")
    return Path(path)
