"""Data the algorithms train on: spaces, normalisation, replay batches, TD(lambda) returns.

* :class:`Spaces` and :class:`Normalization` -- sizes, bounds and the affine maps every algorithm
  uses: observations are standardised with the dataset's mean and standard deviation; continuous
  actions are mapped to ``[-1, 1]`` with the action space's bounds (or the data's range where a
  bound is infinite or unknown). Networks only ever see normalised values; the exported policy
  carries the maps and returns actions in the environment's units.
* :class:`ReplayBuffer` -- the whole dataset as preloaded tensors; batches are drawn by index
  with torch's global CPU generator (seeded by the driver, saved in checkpoints) on every
  device (:func:`oprl_cli.device.cpu_draw`).
* :func:`td_lambda_returns` -- TD(lambda) returns of every transition, vectorised over the whole
  dataset with an associative scan (no Python loop over time steps).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch

from oprl_cli.device import cpu_draw
from oprl_cli.errors import OprlError


def _bounds(space: dict | None, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Finite-or-inf (low, high) arrays of a box-space description from dataset metadata."""
    low = np.full(size, -np.inf)
    high = np.full(size, np.inf)
    if not space or str(space.get("type", "")).lower() != "box":
        return low, high
    for name, arr in (("low", low), ("high", high)):
        v = space.get(name)
        if v is None:
            continue
        flat = np.ravel(np.asarray(v, dtype=object))
        if flat.size == 1:
            flat = np.repeat(flat, size)
        if flat.size != size:
            continue
        arr[:] = [(np.nan if x is None else float(x)) for x in flat]
    low[np.isnan(low)] = -np.inf
    high[np.isnan(high)] = np.inf
    return low, high


@dataclass
class Spaces:
    """Observation and action sizes of a dataset (and so of every network trained on it)."""

    obs_dim: int
    act_dim: int  # vector size, or the number of choices when discrete
    discrete: bool
    low: list[float] | None = None  # finite action bounds (continuous); None where unknown
    high: list[float] | None = None

    @classmethod
    def from_dataset(cls, ds) -> "Spaces":
        if ds.discrete:
            return cls(ds.obs_dim, ds.act_dim, True)
        low, high = _bounds(ds.meta.get("action_space"), ds.act_dim)
        return cls(ds.obs_dim, ds.act_dim, False,
                   [float(x) for x in low], [float(x) for x in high])

    def to_json(self) -> dict:
        d = asdict(self)
        for k in ("low", "high"):
            if d[k] is not None:
                d[k] = [None if not math.isfinite(x) else x for x in d[k]]
        return d

    @classmethod
    def from_json(cls, d: dict) -> "Spaces":
        d = dict(d)
        for k, fill in (("low", -math.inf), ("high", math.inf)):
            if d.get(k) is not None:
                d[k] = [fill if x is None else float(x) for x in d[k]]
        return cls(**d)


@dataclass
class Normalization:
    """Affine maps between environment units and what networks see."""

    obs_shift: np.ndarray  # (obs_dim,) subtract, then divide by obs_scale
    obs_scale: np.ndarray
    act_shift: np.ndarray  # (act_dim,) env action = act_shift + act_scale * normalised
    #                        ((0,) for discrete actions)
    act_scale: np.ndarray

    @classmethod
    def from_dataset(cls, ds, spaces: Spaces, normalize_obs: bool = True) -> "Normalization":
        obs = ds.observations
        if normalize_obs and len(obs):
            mean = obs.mean(axis=0, dtype=np.float64)
            std = obs.std(axis=0, dtype=np.float64)
            std = np.where(std < 1e-6, 1.0, std)
        else:
            mean = np.zeros(spaces.obs_dim)
            std = np.ones(spaces.obs_dim)
        if spaces.discrete:
            a_shift = np.zeros(0)
            a_scale = np.zeros(0)
        else:
            low = np.asarray(spaces.low, np.float64)
            high = np.asarray(spaces.high, np.float64)
            acts = ds.actions
            dmin = acts.min(axis=0).astype(np.float64) if len(acts) else -np.ones(spaces.act_dim)
            dmax = acts.max(axis=0).astype(np.float64) if len(acts) else np.ones(spaces.act_dim)
            low = np.where(np.isfinite(low), low, dmin)
            high = np.where(np.isfinite(high), high, dmax)
            a_shift = 0.5 * (high + low)
            a_scale = 0.5 * (high - low)
            a_scale = np.where(a_scale < 1e-6, 1.0, a_scale)
        return cls(mean.astype(np.float32), std.astype(np.float32),
                   a_shift.astype(np.float32), a_scale.astype(np.float32))


# ---- replay ----------------------------------------------------------------------------------

@dataclass
class Batch:
    """A minibatch of transitions; continuous actions normalised to [-1, 1]."""

    obs: torch.Tensor  # (B, obs_dim) normalised
    act: torch.Tensor  # (B, act_dim) float, or (B,) int64 when discrete
    rew: torch.Tensor  # (B,)
    next_obs: torch.Tensor  # (B, obs_dim) normalised
    done: torch.Tensor  # (B,) 1.0 at terminal transitions (no bootstrap), else 0.0
    target: torch.Tensor | None = None  # AWR: TD(lambda) return of the transition
    weight: torch.Tensor | None = None  # AWR: clipped exp(advantage / temperature)


def recent_start(ds, window: int) -> int:
    """First row of the most recent ``window`` transitions, moved forward to an episode start so
    that only whole episodes are kept (unless the last episode alone is longer). 0 = all."""
    T = len(ds)
    if window is None or window <= 0 or window >= T:
        return 0
    lo = T - int(window)
    starts = ds.episode_starts
    later = starts[starts >= lo]
    return int(later[0]) if len(later) else lo


class ReplayBuffer:
    """The dataset (or its most recent ``window`` transitions) as preloaded, normalised tensors;
    batches are gathered by index."""

    def __init__(self, ds, norm: Normalization, spaces: Spaces, window: int = 0):
        T = len(ds)
        if T == 0:
            raise OprlError(f"{ds.source or 'dataset'}: holds no transitions; nothing to train on")
        self.start = recent_start(ds, window)
        rows = slice(self.start, T)
        T -= self.start
        shift = norm.obs_shift
        scale = norm.obs_scale
        self.obs = torch.from_numpy(((ds.observations[rows] - shift) / scale).astype(np.float32))
        self.next_obs = torch.from_numpy(((ds.next_observations[rows] - shift) / scale)
                                         .astype(np.float32))
        if spaces.discrete:
            a = ds.actions[rows].astype(np.int64)
            if a.min() < 0 or a.max() >= spaces.act_dim:
                raise OprlError(f"{ds.source or 'dataset'}: discrete actions outside "
                                f"0..{spaces.act_dim - 1}")
            self.act = torch.from_numpy(a)
        else:
            a = (ds.actions[rows].astype(np.float32) - norm.act_shift) / norm.act_scale
            self.act = torch.from_numpy(np.clip(a, -1.0, 1.0).astype(np.float32))
        self.rew = torch.from_numpy(ds.rewards[rows].astype(np.float32))
        self.done = torch.from_numpy(ds.terminals[rows].astype(np.float32))
        ends = np.zeros(T, bool)
        e = ds.episode_ends - 1 - self.start
        ends[e[e >= 0]] = True
        self.ends = torch.from_numpy(ends)  # last transition of each episode
        # within an episode next_obs[t] == obs[t+1]: lets AWR evaluate V once per state
        nonend = np.flatnonzero(~ends[:-1]) + self.start
        self.next_is_shift = bool(np.array_equal(ds.next_observations[nonend],
                                                 ds.observations[nonend + 1]))
        self.size = T

    def __len__(self) -> int:
        return self.size

    def batch(self, idx: torch.Tensor, **extra) -> Batch:
        return Batch(self.obs.index_select(0, idx), self.act.index_select(0, idx),
                     self.rew.index_select(0, idx), self.next_obs.index_select(0, idx),
                     self.done.index_select(0, idx), **extra)

    def sample_indices(self, batch_size: int) -> torch.Tensor:
        return cpu_draw(torch.randint, 0, self.size, (batch_size,), device=self.obs.device)

    def sample(self, batch_size: int) -> Batch:
        return self.batch(self.sample_indices(batch_size))


def td_lambda_returns(rewards: np.ndarray, next_values: np.ndarray, ends: np.ndarray,
                      terminals: np.ndarray, discount: float, lam: float) -> np.ndarray:
    """TD(lambda) return of every transition of a flat dataset.

    ``G_t = r_t + discount * ((1 - lam) V(s'_t) + lam G_{t+1})`` inside an episode, and at its
    last transition ``G_t = r_t + discount * V(s'_t)`` (0 instead of V when the transition is
    terminal): the recursion of the AWR paper's code, applied to each episode. Evaluated as a
    linear recurrence with a log-depth associative scan over the whole array (float64).

    rewards, next_values: (T,) float; ends, terminals: (T,) bool (last transition of an episode;
    terminal transition).
    """
    r = np.asarray(rewards, np.float64)
    v = np.asarray(next_values, np.float64)
    ends = np.asarray(ends, bool)
    term = np.asarray(terminals, bool)
    boot = np.where(term, 0.0, v)
    # G_t = b_t + a_t G_{t+1}
    b = np.where(ends, r + discount * boot, r + discount * (1.0 - lam) * v)
    a = np.where(ends, 0.0, discount * lam)
    # reverse time: y_i = b_i + a_i y_{i-1}; Hillis-Steele scan
    b = b[::-1].copy()
    a = a[::-1].copy()
    k = 1
    n = b.shape[0]
    while k < n:
        b[k:] = b[k:] + a[k:] * b[:-k]
        a[k:] = a[k:] * a[:-k]
        if not a.any():
            break
        k *= 2
    return b[::-1].copy()


def td_lambda_reference(rewards, next_values, ends, terminals, discount, lam) -> np.ndarray:
    """Plain backward loop computing the same as :func:`td_lambda_returns` (for tests)."""
    T = len(rewards)
    out = np.zeros(T)
    nxt = 0.0
    for t in reversed(range(T)):
        if ends[t]:
            nxt = rewards[t] + discount * (0.0 if terminals[t] else next_values[t])
        else:
            nxt = rewards[t] + discount * ((1 - lam) * next_values[t] + lam * nxt)
        out[t] = nxt
    return out
