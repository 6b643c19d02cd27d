"""Named preference tasks beyond the dataset's own reward: pure geometry on arrays.

A *task* is what a (simulated) person wants: a ground-truth reward that a teacher answers with
(``oprl label --oracle --task NAME``) and a *behaviour metric* that ``oprl eval --task NAME``
reports beside the task's return. Both are pure functions of the visited states; no gymnasium
import. Maze observations are ``(x, y, vx, vy)`` in Gymnasium-Robotics coordinates (centred on
the maze, y up; see :mod:`oprl_cli.envs.tasks`).

Rewards (``fn(obs, actions, next_obs, meta) -> (T,) float32``, scoring the state after the
step, like every oprl task reward) are functions of the state alone (position and velocity), so
that the state-only reward model can represent them.

* ``medium-constrained`` (maze2d-medium): the goal reward ``exp(-D(p) / GOAL_REACH)``, with ``D`` the
  *geodesic* (corridor) distance from the ball to the goal -- the length of the shortest path
  through the free cells (:mod:`oprl_cli.envs.geodesic`; equal to the straight-line distance
  where the straight line to the goal is free) -- minus ``CONSTRAINT_PENALTY`` while the ball is
  inside :data:`MEDIUM_CONSTRAINT_REGION`, the middle corridor of the medium maze (cells (3, 3)
  and (3, 4): ``-1 <= x <= 1``, ``0 <= y <= 1``). Every route from the left half to the goal
  either crosses it or takes the long way round by the bottom-left corridor (the paper's "more
  round-about, but more preferred, path"). The goal term follows the corridors, as a person
  judging progress would: with the straight-line ``exp(-||p - goal||)`` that long way has two
  local maxima, cells (6, 3) and (5, 4), closer to the goal in straight line than the cells
  that lead on (RESULTS.md section 4); along the corridors it rises all the way. ``GOAL_REACH``
  (3 cells) makes it rise visibly far from the goal too: with ``exp(-D)`` the bottom-left
  corridor, 5-7 cells from the goal, scored 0.001-0.009, too flat for the teacher's answers or
  for AWR on the true reward to favour the long route (AWR 50 iterations on the true reward,
  with a reach of 1 and of 3: RESULTS.md section 4, its log results/constrained-maze.md).
  The penalty still outweighs the goal term everywhere (``exp(.) <= 1``). Metric: share
  of steps inside the region and final (straight-line) distance to the goal, beside the eval
  report's own success rate (came within 0.5 of the goal). The maze layout is the dataset's
  ``meta["maze_map"]`` (maze2d-medium's when absent), the goal ``meta["goal"]``.
* ``orbit-ccw`` / ``orbit-cw`` (maze2d-open): the tangential speed around the arena's centre,
  ``(x vy - y vx) / r`` (positive counter-clockwise; negated for ``cw``), counted only at
  ``r >= ORBIT_MIN_RADIUS`` so that circling on the spot earns nothing, clipped to
  ``+-ORBIT_SPEED_CLIP``. Metric: signed revolutions swept around the centre per episode (the
  unwrapped angle of ``(x, y)`` summed over steps, / 2 pi), and the same over the last 100
  steps (is it still turning?).
* ``stay-top`` (maze2d-open): 1 while the ball is in the top row of the arena (``y >= 0.5``).
* ``z-shape``, ``digit-2`` (maze2d-open): a polyline drawn in the arena
  (:data:`SHAPE_PATHS`); reward ``exp(-(d / SHAPE_SIGMA)^2) * (1 + tanh(v . t) ) / 2`` with ``d``
  the distance to the path and ``t`` the path's unit tangent at the nearest point: being near
  the path, moving along it in its drawing direction. Metric (also for ``stay-top``, whose path
  is the top row's centre line): share of steps within ``SHAPE_NEAR`` of the path, and coverage,
  the share of the path's length (points every 0.1) that the ball passed within ``SHAPE_NEAR``
  of.
* CartPole tasks (``cartpole-balance``, ``-alive``, ``-windmill-cw``, ``-ccw``): their rewards
  are indicators, so the metric is the number of steps (of 200) in which the behaviour is shown,
  the paper's table unit.
* ``maze-dense`` / ``maze-sparse``: final distance to the goal (success is the eval report's
  own ``success_rate``).
"""

from __future__ import annotations

import math

import numpy as np

from oprl_cli.envs.geodesic import geodesic_distance
from oprl_cli.envs.tasks import MAZES, goal_of, maze_map_for

# ---- constants (documented in the module docstring and in each task's help) -------------------

#: (x_min, x_max, y_min, y_max) of the medium maze's constraint region (cells (3,3) and (3,4))
MEDIUM_CONSTRAINT_REGION = (-1.0, 1.0, 0.0, 1.0)
CONSTRAINT_PENALTY = 1.0
#: length scale (maze cells) of medium-constrained's goal term exp(-D / GOAL_REACH)
GOAL_REACH = 3.0
ORBIT_MIN_RADIUS = 0.5
ORBIT_SPEED_CLIP = 3.0
SHAPE_SIGMA = 0.35
SHAPE_NEAR = 0.35
SUCCESS_RADIUS = 0.5

#: polylines in maze2d-open coordinates (the free arena is x in [-2.5, 2.5], y in [-1.5, 1.5])
SHAPE_PATHS: dict[str, tuple[tuple[float, float], ...]] = {
    "stay-top": ((-2.0, 1.0), (2.0, 1.0)),
    "z-shape": ((-2.0, 1.0), (2.0, 1.0), (-2.0, -1.0), (2.0, -1.0)),
    "digit-2": ((-1.6, 0.6), (-0.9, 1.1), (0.9, 1.1), (1.6, 0.5), (-1.6, -1.0), (1.6, -1.0)),
}


def _xy(s: np.ndarray) -> np.ndarray:
    return np.asarray(s, np.float64)[:, :2]


def _v(s: np.ndarray) -> np.ndarray:
    return np.asarray(s, np.float64)[:, 2:4]


# ---- constrained medium maze --------------------------------------------------------------------

def in_region(states, region=MEDIUM_CONSTRAINT_REGION) -> np.ndarray:
    p = _xy(states)
    x0, x1, y0, y1 = region
    return (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)


def _layout(meta: dict) -> tuple[str, ...]:
    """The dataset's maze layout (``meta["maze_map"]``, or the known layout its name gives);
    maze2d-medium's when neither is there."""
    return tuple(maze_map_for(meta or {}) or MAZES["maze2d-medium"].layout)


def corridor_distance(states, meta) -> np.ndarray:
    """Geodesic distance ``(N,)`` from each state's (x, y) to the goal, through the maze's free
    cells (:func:`oprl_cli.envs.geodesic.geodesic_distance`)."""

    return geodesic_distance(_xy(states), _layout(meta), goal_of(meta))


def medium_constrained(obs, actions, next_obs, meta) -> np.ndarray:
    d = corridor_distance(next_obs, meta)
    return (np.exp(-d / GOAL_REACH) - CONSTRAINT_PENALTY * in_region(next_obs)).astype(np.float32)


def goal_metrics(states, meta) -> dict[str, float]:
    """Distance to the goal at the episode's end. (Success -- the ball within
    ``SUCCESS_RADIUS`` of the goal at some step -- is the eval report's own ``success_rate``,
    reported for every maze.)"""
    d = np.sqrt(((_xy(states) - goal_of(meta)) ** 2).sum(axis=1))
    return {"final_distance": float(d[-1]) if d.size else float("nan")}


def constrained_metrics(states, meta) -> dict[str, float]:
    out = goal_metrics(states, meta)
    out["region_share"] = float(in_region(states).mean()) if len(states) else 0.0
    return out


# ---- orbits ---------------------------------------------------------------------------------------

def tangential_speed(states) -> np.ndarray:
    p, v = _xy(states), _v(states)
    r = np.sqrt((p * p).sum(axis=1))
    return (p[:, 0] * v[:, 1] - p[:, 1] * v[:, 0]) / np.maximum(r, 1e-6), r


def _orbit(next_obs, sign: float) -> np.ndarray:
    vt, r = tangential_speed(next_obs)
    out = np.clip(sign * vt, -ORBIT_SPEED_CLIP, ORBIT_SPEED_CLIP) * (r >= ORBIT_MIN_RADIUS)
    return out.astype(np.float32)


def orbit_ccw(obs, actions, next_obs, meta) -> np.ndarray:
    return _orbit(next_obs, 1.0)


def orbit_cw(obs, actions, next_obs, meta) -> np.ndarray:
    return _orbit(next_obs, -1.0)


def swept_angle(states) -> np.ndarray:
    """Signed angle (radians, counter-clockwise positive) of ``(x, y)`` around the centre swept
    by each step of a trajectory: ``(T - 1,)``, each in (-pi, pi]."""
    p = _xy(states)
    if len(p) < 2:
        return np.zeros(0)
    a, b = p[:-1], p[1:]
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    dot = (a * b).sum(axis=1)
    return np.arctan2(cross, dot)


def orbit_metrics(states, meta) -> dict[str, float]:
    """Signed revolutions per episode and in its last 100 steps (positive = counter-clockwise)."""
    d = swept_angle(states)
    return {"revolutions": float(d.sum() / (2 * math.pi)),
            "revolutions_last100": float(d[-100:].sum() / (2 * math.pi))}


# ---- shapes in the open maze ------------------------------------------------------------------------

def path_distance(points, path) -> tuple[np.ndarray, np.ndarray]:
    """Distance from each point to a polyline and the polyline's unit tangent at the nearest
    point: ``((N,), (N, 2))``."""
    q = np.asarray(points, np.float64)[:, :2]
    P = np.asarray(path, np.float64)
    a, b = P[:-1], P[1:]
    ab = b - a
    L2 = (ab * ab).sum(axis=1)
    t = ((q[:, None, :] - a[None]) * ab[None]).sum(-1) / L2[None]
    t = np.clip(t, 0.0, 1.0)
    near = a[None] + t[..., None] * ab[None]
    d2 = ((q[:, None, :] - near) ** 2).sum(-1)
    k = d2.argmin(axis=1)
    tangent = ab[k] / np.sqrt(L2[k])[:, None]
    return np.sqrt(d2[np.arange(len(q)), k]), tangent


def path_points(path, spacing: float = 0.1) -> np.ndarray:
    """Points every ``spacing`` along a polyline (its ends included)."""
    P = np.asarray(path, np.float64)
    out = [P[0]]
    for a, b in zip(P[:-1], P[1:]):
        n = max(1, int(math.ceil(np.linalg.norm(b - a) / spacing)))
        out.extend(a + (b - a) * (i / n) for i in range(1, n + 1))
    return np.asarray(out)


def _shape_reward(name: str):
    path = SHAPE_PATHS[name]

    def fn(obs, actions, next_obs, meta) -> np.ndarray:
        d, t = path_distance(next_obs, path)
        along = (_v(next_obs) * t).sum(axis=1)
        return (np.exp(-(d / SHAPE_SIGMA) ** 2) * 0.5 * (1.0 + np.tanh(along))).astype(np.float32)

    fn.__name__ = name.replace("-", "_")
    return fn


def stay_top(obs, actions, next_obs, meta) -> np.ndarray:
    return (_xy(next_obs)[:, 1] >= 0.5).astype(np.float32)


def shape_metrics(name: str):
    path = SHAPE_PATHS[name]
    pts = path_points(path)

    def metric(states, meta) -> dict[str, float]:
        p = _xy(states)
        if not len(p):
            return {"near_share": 0.0, "coverage": 0.0}
        d, _ = path_distance(p, path)
        dd = np.sqrt(((pts[:, None, :] - p[None]) ** 2).sum(-1)).min(axis=1)
        out = {"near_share": float((d <= SHAPE_NEAR).mean()),
               "coverage": float((dd <= SHAPE_NEAR).mean())}
        if name == "stay-top":
            out["top_share"] = float((p[:, 1] >= 0.5).mean())
        return out

    return metric


z_shape = _shape_reward("z-shape")
digit_2 = _shape_reward("digit-2")


# ---- cartpole ---------------------------------------------------------------------------------------

def steps_metric(reward_fn):
    """For an indicator reward: the number of steps in which it is 1 (the paper's unit)."""

    def metric(states, meta) -> dict[str, float]:
        s = np.asarray(states)[1:]  # the state after each step, as the reward scores it
        if len(s) == 0:
            return {"steps": 0.0}
        return {"steps": float(np.asarray(reward_fn(s, None, s, meta)).sum())}

    return metric
