"""Task rewards: ground truth for simulated teachers, relabelling and evaluation.

A task reward is a pure function of arrays: ``fn(obs, actions, next_obs, meta) -> (T,) float32``.
Like the environments themselves, each scores the state *after* the transition
(``next_obs``). ``meta`` is the dataset metadata (the maze rewards read ``meta["goal"]``).

CartPole behaviours (observation ``(x, x_dot, theta, theta_dot)``; Gymnasium's sign convention:
``theta > 0`` is the pole tilted to the right of upright, x to the right, so a growing
``theta`` turns the pole clockwise as drawn with x to the right and y up). "In view" means the
cart is on the drawn track, ``|x| <= 2.4``. Following the paper's Table (steps out of 200 in
which a behaviour is shown):

* ``cartpole-balance``: 1 when the pole is within 24 degrees of upright (theta wrapped to
  [-pi, pi], so a pole that has swung all the way round counts again) and the cart is in view.
  The paper's text says 24 degrees; on our random data this counts about twice the steps of
  the paper's "Offline Data" row (RESULTS.md section 3 has both).
* ``cartpole-alive``: 1 when Gymnasium's CartPole-v1 would not have terminated
  (``|x| <= 2.4`` and the *unwrapped* ``|theta| <= 12`` degrees, its own test). On our random
  data this matches the paper's "Offline Data" row (RESULTS.md section 3): we believe the paper
  counted this. Offered so that the table can be reproduced.
* ``cartpole-windmill-cw`` / ``-ccw``: 1 when the cart is in view and the pole turns clockwise
  (``theta_dot > 0``) / counter-clockwise (``theta_dot < 0``), the paper's "sign of the angular
  velocity" (the data's counts beside the paper's: RESULTS.md section 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from oprl_cli.envs import behaviours as b
from oprl_cli.envs.tasks import goal_of
from oprl_cli.registry import Registry

RewardFn = Callable[[np.ndarray, np.ndarray, np.ndarray, dict], np.ndarray]


@dataclass(frozen=True)
class TaskReward:
    """A named task: its reward and, optionally, the behaviour metric ``oprl eval --task`` reports
    beside the task return (``metric(states (T + 1, d), meta) -> {name: float}`` per episode)."""

    name: str
    description: str
    fn: RewardFn
    metric: Callable[[np.ndarray, dict], dict] | None = None

    def __call__(self, obs, actions, next_obs, meta=None) -> np.ndarray:
        return self.fn(np.asarray(obs), np.asarray(actions), np.asarray(next_obs), meta or {})


# ---- maze ------------------------------------------------------------------------------------

MAZE_SPARSE_RADIUS = 0.5  # D4RL's maze2d sparse reward (Gymnasium-Robotics uses 0.45)


def _goal_distance(next_obs: np.ndarray, meta: dict) -> np.ndarray:
    d = next_obs[:, :2].astype(np.float64) - goal_of(meta)
    return np.sqrt((d * d).sum(axis=1))


def maze_dense(obs, actions, next_obs, meta) -> np.ndarray:
    return np.exp(-_goal_distance(next_obs, meta)).astype(np.float32)


def maze_sparse(obs, actions, next_obs, meta) -> np.ndarray:
    return (_goal_distance(next_obs, meta) <= MAZE_SPARSE_RADIUS).astype(np.float32)


# ---- cartpole --------------------------------------------------------------------------------

CARTPOLE_X_VIEW = 2.4
BALANCE_DEG = 24.0
ALIVE_RAD = 12 * 2 * math.pi / 360  # CartPole-v1's own expression


def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(theta, np.float64) + np.pi) % (2 * np.pi) - np.pi


def _in_view(s: np.ndarray) -> np.ndarray:
    return np.abs(s[:, 0].astype(np.float64)) <= CARTPOLE_X_VIEW


def cartpole_balance(obs, actions, next_obs, meta) -> np.ndarray:
    up = np.abs(wrap_angle(next_obs[:, 2])) <= math.radians(BALANCE_DEG)
    return (up & _in_view(next_obs)).astype(np.float32)


def cartpole_alive(obs, actions, next_obs, meta) -> np.ndarray:
    up = np.abs(next_obs[:, 2].astype(np.float64)) <= ALIVE_RAD
    return (up & _in_view(next_obs)).astype(np.float32)


def cartpole_windmill_cw(obs, actions, next_obs, meta) -> np.ndarray:
    return ((next_obs[:, 3] > 0) & _in_view(next_obs)).astype(np.float32)


def cartpole_windmill_ccw(obs, actions, next_obs, meta) -> np.ndarray:
    return ((next_obs[:, 3] < 0) & _in_view(next_obs)).astype(np.float32)


TASK_REWARDS: dict[str, TaskReward] = {
    r.name: r for r in [
        TaskReward("maze-dense", "exp(-distance) from the ball (x, y) after the step to the "
                   "fixed evaluation goal (meta 'goal')", maze_dense),
        TaskReward("maze-sparse", f"1 when the ball is within {MAZE_SPARSE_RADIUS} of the fixed "
                   "evaluation goal after the step (D4RL's sparse maze2d reward)", maze_sparse),
        TaskReward("cartpole-balance", "1 when the pole is within 24 degrees of upright (theta "
                   "wrapped to [-pi, pi]) and the cart is in view (|x| <= 2.4)", cartpole_balance),
        TaskReward("cartpole-alive", "1 when CartPole-v1 would not have terminated: |x| <= 2.4 "
                   "and unwrapped |theta| <= 12 degrees (reproduces the paper's balance counts)",
                   cartpole_alive),
        TaskReward("cartpole-windmill-cw", "1 when the cart is in view (|x| <= 2.4) and the pole "
                   "turns clockwise (theta_dot > 0)", cartpole_windmill_cw),
        TaskReward("cartpole-windmill-ccw", "1 when the cart is in view (|x| <= 2.4) and the pole "
                   "turns counter-clockwise (theta_dot < 0)", cartpole_windmill_ccw),
    ]
}


def _behaviour_tasks() -> list[TaskReward]:
    """The named preference tasks of :mod:`oprl_cli.envs.behaviours`, and the metrics of the
    tasks above."""

    x0, x1, y0, y1 = b.MEDIUM_CONSTRAINT_REGION
    shape = {n: " -> ".join(f"({x:g}, {y:g})" for x, y in b.SHAPE_PATHS[n])
             for n in ("z-shape", "digit-2")}
    return [
        TaskReward("medium-constrained", "maze2d-medium: exp(-D / "
                   f"{b.GOAL_REACH:g}), D = geodesic distance to the goal "
                   "(the shortest path through the free cells; the straight line where that is "
                   f"free), - {b.CONSTRAINT_PENALTY:g} while inside the middle region {x0:g} <= x "
                   f"<= {x1:g}, {y0:g} <= y <= {y1:g}; metric: share of steps in the region (and "
                   "the report's success rate)",
                   b.medium_constrained, b.constrained_metrics),
        TaskReward("orbit-ccw", "maze2d-open: tangential speed around the centre (x vy - y vx) / r "
                   f"(counter-clockwise +), 0 where r < {b.ORBIT_MIN_RADIUS:g}, clipped to "
                   f"+-{b.ORBIT_SPEED_CLIP:g}; metric: signed revolutions per episode (and in its "
                   "last 100 steps)", b.orbit_ccw, b.orbit_metrics),
        TaskReward("orbit-cw", "maze2d-open: minus orbit-ccw's tangential speed (clockwise +); "
                   "metric: signed revolutions per episode (clockwise negative)", b.orbit_cw,
                   b.orbit_metrics),
        TaskReward("stay-top", "maze2d-open: 1 while the ball is in the top row (y >= 0.5); "
                   "metric: share of steps near the top row's centre line, its coverage, share "
                   "of steps in the top row", b.stay_top, b.shape_metrics("stay-top")),
        TaskReward("z-shape", "maze2d-open: exp(-(d / "
                   f"{b.SHAPE_SIGMA:g})^2) (1 + tanh(v . t)) / 2, d = distance to the path "
                   f"{shape['z-shape']}, t its tangent; metric: share of steps within "
                   f"{b.SHAPE_NEAR:g} of the path and the share of the path covered",
                   b.z_shape, b.shape_metrics("z-shape")),
        TaskReward("digit-2", "maze2d-open: like z-shape along a drawn 2, "
                   f"{shape['digit-2']}; metric: share of steps near the path, path coverage",
                   b.digit_2, b.shape_metrics("digit-2")),
    ]


def _with_metrics() -> None:

    for name in ("maze-dense", "maze-sparse"):
        TASK_REWARDS[name] = replace(TASK_REWARDS[name], metric=b.goal_metrics)
    for name in ("cartpole-balance", "cartpole-alive", "cartpole-windmill-cw",
                 "cartpole-windmill-ccw"):
        TASK_REWARDS[name] = replace(TASK_REWARDS[name],
                                     metric=b.steps_metric(TASK_REWARDS[name].fn))
    for t in _behaviour_tasks():
        TASK_REWARDS[t.name] = t


_with_metrics()


def _adapt(name: str, obj) -> TaskReward:
    """A plugin's ``oprl.tasks`` entry: a :class:`TaskReward`, or a plain function
    ``fn(obs, actions, next_obs, meta) -> (T,) float32`` (its docstring's first line
    describes it)."""
    if isinstance(obj, TaskReward):
        return obj if obj.name == name else TaskReward(name, obj.description, obj.fn, obj.metric)
    if callable(obj):
        doc = (getattr(obj, "__doc__", None) or "").strip().splitlines()
        return TaskReward(name, doc[0] if doc else name, obj)
    raise TypeError(f"expected a TaskReward or a function (obs, actions, next_obs, meta), got "
                    f"{type(obj).__name__}")




#: name -> :class:`TaskReward`: :data:`TASK_REWARDS` (built in), then the ``oprl.tasks`` entry
#: points of installed plugins. ``label --oracle --task``, ``relabel --reward task:NAME`` and
#: ``eval --task`` look names up here.
TASK_REGISTRY = Registry("task reward", "oprl.tasks", TASK_REWARDS, _adapt)


def get_task_reward(name: str) -> TaskReward:
    """The task reward ``name`` (built in or a plugin's); OprlError listing the names."""
    return TASK_REGISTRY.get(name)


def task_reward_names() -> list[str]:
    return TASK_REGISTRY.names()
