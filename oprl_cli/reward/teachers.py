"""Simulated teachers (B-Pref, Lee et al. 2021): answer queries from a known reward.

A teacher compares the returns of snippets A and B under a reward: the dataset's own
(ground-truth) rewards, or a named task reward from :mod:`oprl_cli.envs.task_rewards`. B-Pref's
knobs, applied in B-Pref's order:

1. ``skip_below``: when both undiscounted returns are below it, the teacher skips (label -1);
2. ``equal_within``: when the undiscounted returns differ by less than it, "equally good" (2);
3. otherwise the preference uses the *myopic* return, step ``t`` of ``L`` weighted by
   ``gamma ** (L - 1 - t)`` (``gamma = 1``: plain sum; smaller: the end matters more), and
   ``beta`` (Boltzmann rationality): ``beta = inf`` answers exactly (A when its return is
   larger, B when smaller, equal on an exact tie); finite ``beta`` answers A with probability
   ``sigmoid(beta (R_A - R_B))``;
4. ``mistake``: each A/B answer is flipped with this probability.

Thresholds are absolute, in units of the reward's return over a snippet (B-Pref scales them by
the average return; here the user states them in the reward's own units). Every random draw
comes from the seed: the same seed gives the same answers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from oprl_cli.errors import OprlError
from oprl_cli.formats.labels import LABEL_A, LABEL_B, LABEL_EQUAL, LABEL_SKIP


@dataclass
class TeacherConfig:
    """A simulated teacher (B-Pref's knobs; see the module doc).

    reward: ``gt`` (the dataset's rewards) or a task-reward name (``oprl_cli.envs.task_rewards``).
    beta: Boltzmann rationality; ``inf`` = perfectly rational.
    gamma: myopic discount in (0, 1]; step t of L weighs ``gamma ** (L - 1 - t)``.
    mistake: probability of flipping an A/B answer.
    skip_below: skip when both snippet returns are below this (None: never skip).
    equal_within: answer "equal" when returns differ by less than this (None: only exact ties
        of a rational teacher are equal).
    """

    reward: str = "gt"
    beta: float = math.inf
    gamma: float = 1.0
    mistake: float = 0.0
    skip_below: float | None = None
    equal_within: float | None = None

    def validate(self) -> "TeacherConfig":
        if not (self.beta > 0):
            raise OprlError(f"--beta must be positive (inf = perfectly rational), got {self.beta}")
        if not (0 < self.gamma <= 1):
            raise OprlError(f"--gamma must be in (0, 1], got {self.gamma}")
        if not (0 <= self.mistake <= 1):
            raise OprlError(f"--mistake must be a probability in [0, 1], got {self.mistake}")
        if self.equal_within is not None and self.equal_within < 0:
            raise OprlError(f"--equal-within must be >= 0, got {self.equal_within}")
        for name in ("skip_below", "equal_within"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(v):
                raise OprlError(f"--{name.replace('_', '-')} must be finite, got {v}")
        return self

    def describe(self) -> str:
        def f(v):
            return "none" if v is None else ("inf" if v == math.inf else f"{v:g}")

        return (f"oracle:{self.reward} beta={f(self.beta)} gamma={f(self.gamma)} "
                f"mistake={f(self.mistake)} skip_below={f(self.skip_below)} "
                f"equal_within={f(self.equal_within)}")


def snippet_sums(rewards: np.ndarray, starts: np.ndarray, length: int,
                 gamma: float = 1.0) -> np.ndarray:
    """``(N,)`` returns of ``length``-step snippets from per-row ``rewards``, step ``t``
    weighted by ``gamma ** (length - 1 - t)``."""
    rows = np.asarray(starts, np.int64)[:, None] + np.arange(int(length))
    w = np.float64(gamma) ** np.arange(int(length) - 1, -1, -1, dtype=np.float64)
    return np.asarray(rewards, np.float64)[rows] @ w


def answer(cfg: TeacherConfig, ret_a: np.ndarray, ret_b: np.ndarray, disc_a: np.ndarray,
           disc_b: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Labels from undiscounted (``ret_*``) and myopic (``disc_*``) returns; see module doc."""
    n = int(np.asarray(ret_a).shape[0])
    u_pref = rng.random(n)  # drawn whatever the knobs, so answers depend only on the seed
    u_flip = rng.random(n)
    d = np.asarray(disc_a, np.float64) - np.asarray(disc_b, np.float64)
    if math.isinf(cfg.beta):
        lab = np.where(d > 0, LABEL_A, np.where(d < 0, LABEL_B, LABEL_EQUAL))
    else:
        p_a = 0.5 * (1.0 + np.tanh(0.5 * cfg.beta * d))
        lab = np.where(u_pref < p_a, LABEL_A, LABEL_B)
    lab = lab.astype(np.int8)
    flip = (u_flip < cfg.mistake) & (lab != LABEL_EQUAL)
    lab[flip] = np.where(lab[flip] == LABEL_A, LABEL_B, LABEL_A)
    ra = np.asarray(ret_a, np.float64)
    rb = np.asarray(ret_b, np.float64)
    if cfg.equal_within is not None:
        lab[np.abs(ra - rb) < cfg.equal_within] = LABEL_EQUAL
    if cfg.skip_below is not None:
        lab[np.maximum(ra, rb) < cfg.skip_below] = LABEL_SKIP
    return lab


def teacher_rewards(ds, cfg: TeacherConfig, rows: np.ndarray | None = None) -> np.ndarray:
    """Per-row rewards the teacher judges by: ``(len(ds),)``, only ``rows`` filled when given
    (task rewards are computed for those rows only)."""
    if cfg.reward == "gt":
        return np.asarray(ds.rewards, np.float64)
    try:
        from oprl_cli.envs.task_rewards import get_task_reward
    except ImportError as e:  # pragma: no cover - the task registry ships with oprl
        raise OprlError(f"task rewards are unavailable ({e}); use --task gt") from e
    task = get_task_reward(cfg.reward)
    out = np.zeros(len(ds), np.float64)
    rows = np.arange(len(ds)) if rows is None else np.unique(np.asarray(rows, np.int64))
    acts = ds.actions[rows]
    r = task.fn(ds.observations[rows], acts, ds.next_observations[rows], ds.meta)
    r = np.asarray(r, np.float64).reshape(-1)
    if r.shape[0] != rows.shape[0] or not np.isfinite(r).all():
        raise OprlError(f"task reward '{cfg.reward}' returned {r.shape[0]} values for "
                        f"{rows.shape[0]} rows or non-finite values")
    out[rows] = r
    return out


def teach(ds, cfg: TeacherConfig, start_a, start_b, length, seed: int) -> np.ndarray:
    """Answer queries ``(start_a, start_b, length)`` on dataset ``ds``: ``(N,)`` int8 labels."""
    cfg.validate()
    start_a = np.asarray(start_a, np.int64).reshape(-1)
    start_b = np.asarray(start_b, np.int64).reshape(-1)
    length = np.broadcast_to(np.asarray(length, np.int64), start_a.shape)
    N = start_a.shape[0]
    if N == 0:
        return np.zeros(0, np.int8)
    if (np.maximum(start_a, start_b) + length).max() > len(ds) or \
            min(start_a.min(), start_b.min()) < 0:
        raise OprlError("a query's snippet lies outside the dataset; the queries do not belong "
                        "to this dataset")
    rows = np.concatenate([(s[:, None] + np.arange(L)).ravel()
                           for L in np.unique(length)
                           for s in (start_a[length == L], start_b[length == L])])
    r = teacher_rewards(ds, cfg, rows)
    ra = np.empty(N)
    rb = np.empty(N)
    da = np.empty(N)
    db = np.empty(N)
    for L in np.unique(length):
        m = length == L
        ra[m] = snippet_sums(r, start_a[m], L)
        rb[m] = snippet_sums(r, start_b[m], L)
        if cfg.gamma == 1.0:
            da[m], db[m] = ra[m], rb[m]
        else:
            da[m] = snippet_sums(r, start_a[m], L, cfg.gamma)
            db[m] = snippet_sums(r, start_b[m], L, cfg.gamma)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x7EAC]))
    return answer(cfg, ra, rb, da, db, rng)
