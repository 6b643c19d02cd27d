"""PointMaze data as D4RL made it: a shortest-path waypoint controller and a fast collector.

Controller (:class:`WaypointController`), after D4RL's ``WaypointController``:

* the plan is the shortest path over free grid cells (breadth-first search, ties broken in a
  fixed order: up, down, left, right) from the ball's cell to the target's cell;
* every waypoint but the last is its cell's centre jittered uniformly by up to ``jitter`` (0.2)
  in x and y; the last waypoint is the target itself;
* action = clip(10 * (waypoint - position) - 1 * velocity, -1, 1); a waypoint counts as passed
  within ``reach`` (0.1) of it; if the ball strays into a cell off its plan (action noise,
  bumping a wall) it re-plans from where it is.

Collector (:func:`collect_maze`): one long run; the ball is placed once (random free cell, up
to 0.25 from its centre, as Gymnasium-Robotics resets), then driven to random target cells
(uniform over the free cells other than the ball's, the target up to 0.1 from the cell centre
as D4RL's ``set_target``). Reaching a target (within ``reach``; D4RL's extra test that the ball
moves less than 0.1 per step always holds here, since PointMaze caps speed at 5 = 0.05 per
step) draws a new one *without* resetting the ball; so does failing to reach it within
``max_target_steps`` (a safety net; it does not fire with the default settings). Optional
Gaussian action noise (sd ``noise``) is added before the final clip.

The run is cut into episodes of the evaluation length (see :mod:`oprl_cli.envs.tasks`), each
marked by a timeout; ``next_observations`` run on across the cuts. Rewards are the dense ground
truth ``exp(-||(x, y) - goal||)`` after each step to the fixed evaluation goal (the goal
cell's centre). ``infos``: ``qpos``, ``qvel`` (float64, before the step: ``infos`` + actions
replay the run exactly) and ``target`` (the target being driven to).

Speed: the environment's own MuJoCo model and data are stepped directly with
``mujoco.mj_step`` doing exactly what ``PointEnv.step`` does (clip the action, cap the velocity
at +-5, one physics step of 0.01 s). Actions are rounded to float32 before they are applied, so
the stored float32 actions reproduce the stored states bit for bit through ``env.step``
(tested). This runs several times faster than ``env.step`` through gymnasium's wrappers
(~100,000 against ~16,500 steps per second here).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from oprl_cli.envs.make import make_env
from oprl_cli.envs.task_rewards import get_task_reward
from oprl_cli.envs.tasks import (MazeTask, cell_xy, free_cells, maze_env_spec, maze_eval_env_spec,
                                 xy_cell)
from oprl_cli.errors import OprlError
from oprl_cli.formats.dataset_type import Dataset

P_GAIN = 10.0
D_GAIN = -1.0
REACH = 0.1           # waypoint / target reached within this distance
JITTER = 0.2          # non-final waypoints: cell centre + U(-0.2, 0.2) in x and y
TARGET_NOISE = 0.1    # targets: cell centre + U(-0.1, 0.1) (D4RL's set_target)
START_NOISE = 0.25    # start: cell centre + U(-0.25, 0.25) (Gymnasium-Robotics' reset noise)
MAX_VELOCITY = 5.0    # PointEnv._clip_velocity

_MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))  # up, down, left, right (row, col)


class ShortestPaths:
    """All-pairs shortest paths over a maze's free cells (4-connected), by BFS."""

    def __init__(self, layout):
        self.layout = tuple(layout)
        self.cells = free_cells(self.layout)
        self.free = set(self.cells)
        self.dist: dict[tuple, dict[tuple, int]] = {}
        self._next: dict[tuple, dict[tuple, tuple]] = {}
        for tgt in self.cells:
            dist = {tgt: 0}
            nxt = {}
            q = deque([tgt])
            while q:
                c = q.popleft()
                for dr, dc in _MOVES:
                    n = (c[0] + dr, c[1] + dc)
                    if n in self.free and n not in dist:
                        dist[n] = dist[c] + 1
                        q.append(n)
            for c in dist:
                if c == tgt:
                    continue
                for dr, dc in _MOVES:  # first neighbour one step closer: fixed tie-break
                    n = (c[0] + dr, c[1] + dc)
                    if dist.get(n, -1) == dist[c] - 1:
                        nxt[c] = n
                        break
            self.dist[tgt] = dist
            self._next[tgt] = nxt

    def path(self, start: tuple, target: tuple) -> list[tuple]:
        """Cells after ``start`` up to and including ``target`` ([] when they are equal)."""
        if target not in self.free:
            raise OprlError(f"maze cell {target} is a wall")
        if start not in self.dist[target]:
            raise OprlError(f"maze cell {target} cannot be reached from {start}")
        nxt = self._next[target]
        out = []
        c = start
        while c != target:
            c = nxt[c]
            out.append(c)
        return out

    def nearest_free(self, x: float, y: float) -> tuple:
        return min(self.cells, key=lambda c: (cell_xy(self.layout, *c)[0] - x) ** 2 +
                   (cell_xy(self.layout, *c)[1] - y) ** 2)


class WaypointController:
    """Drives the ball along jittered shortest-path waypoints to a target (see module doc).

    Pure-Python scalar arithmetic: one :meth:`act` costs about a microsecond.
    """

    def __init__(self, layout, rng: np.random.Generator, jitter: float = JITTER,
                 reach: float = REACH, p_gain: float = P_GAIN, d_gain: float = D_GAIN,
                 paths: ShortestPaths | None = None):
        self.layout = tuple(layout)
        self.paths = paths or ShortestPaths(self.layout)
        self.rng = rng
        self.jitter = float(jitter)
        self.reach2 = float(reach) ** 2
        self.p_gain = float(p_gain)
        self.d_gain = float(d_gain)
        self._h2 = len(self.layout) / 2.0
        self._w2 = len(self.layout[0]) / 2.0
        self.target = (0.0, 0.0)
        self.waypoints: list[tuple[float, float]] = []
        self.plan_cells: list[tuple[int, int]] = []
        self.idx = 0
        self.replans = 0

    def _cell(self, x: float, y: float) -> tuple[int, int]:
        return (math.floor(self._h2 - y), math.floor(x + self._w2))

    def set_target(self, x: float, y: float, tx: float, ty: float) -> None:
        """Plan from the ball at (x, y) to the target (tx, ty)."""
        self.target = (float(tx), float(ty))
        self._plan(x, y)

    def _plan(self, x: float, y: float) -> None:
        start = self._cell(x, y)
        if start not in self.paths.free:
            start = self.paths.nearest_free(x, y)
        tcell = xy_cell(self.layout, *self.target)
        cells = self.paths.path(start, tcell)
        wps = []
        if len(cells) > 1:
            jit = self.rng.uniform(-self.jitter, self.jitter, size=(len(cells) - 1, 2))
            for (r, c), (jx, jy) in zip(cells[:-1], jit.tolist()):
                cx, cy = cell_xy(self.layout, r, c)
                wps.append((cx + jx, cy + jy))
        wps.append(self.target)
        self.waypoints = wps
        self.plan_cells = [start] + cells  # waypoints[i] lies in plan_cells[i + 1]
        if not cells:
            self.plan_cells.append(start)
        self.idx = 0

    def reached(self, x: float, y: float) -> bool:
        tx, ty = self.target
        return (tx - x) ** 2 + (ty - y) ** 2 < self.reach2

    def act(self, x: float, y: float, vx: float, vy: float) -> tuple[float, float]:
        """Clipped PD action toward the current waypoint (advancing / re-planning first)."""
        i = self.idx
        cell = self._cell(x, y)
        if cell != self.plan_cells[i] and cell != self.plan_cells[i + 1]:
            if cell in self.paths.free:  # strayed off the plan: re-plan from here
                self.replans += 1
                self._plan(x, y)
                i = 0
        wx, wy = self.waypoints[i]
        if i < len(self.waypoints) - 1 and (wx - x) ** 2 + (wy - y) ** 2 < self.reach2:
            i += 1
            self.idx = i
            wx, wy = self.waypoints[i]
        ax = self.p_gain * (wx - x) + self.d_gain * vx
        ay = self.p_gain * (wy - y) + self.d_gain * vy
        ax = 1.0 if ax > 1.0 else (-1.0 if ax < -1.0 else ax)
        ay = 1.0 if ay > 1.0 else (-1.0 if ay < -1.0 else ay)
        return ax, ay


def _env_model(spec: dict):
    env = make_env(spec)
    u = env.unwrapped
    return env, u.model, u.data


def collect_maze(task: MazeTask, steps: int, seed: int = 0, noise: float = 0.0,
                 progress: Callable[[int, int], None] | None = None,
                 max_target_steps: int | None = None):
    """Run the controller for ``steps`` steps (see the module doc); returns a ``Dataset``."""
    if steps <= 0:
        raise OprlError(f"--steps must be positive, got {steps}")
    if noise < 0:
        raise OprlError(f"--noise must be >= 0 (a standard deviation), got {noise}")
    max_target_steps = int(max_target_steps or 2 * task.eval_steps)
    rng = np.random.default_rng(seed)
    env, m, d = _env_model(maze_env_spec(task))
    paths = ShortestPaths(task.layout)
    ctl = WaypointController(task.layout, rng, paths=paths)
    nz = (rng.standard_normal((steps, 2)) * noise).tolist() if noise > 0 else None
    _place_ball(m, d, task.layout, paths.cells, rng)
    run = _drive(ctl, m, d, task.layout, paths.cells, rng, steps, nz, max_target_steps,
                 progress)
    env.close()
    return _maze_dataset(task, run, seed, noise, ctl.replans, max_target_steps, progress)


def _place_ball(m, d, layout, cells, rng) -> None:
    """The ball at rest in a random free cell (jittered), once, before the long run."""
    import mujoco  # lazy: MuJoCo is imported only to collect

    r0, c0 = cells[int(rng.integers(len(cells)))]
    sx, sy = cell_xy(layout, r0, c0)
    sx, sy = (np.array([sx, sy]) + rng.uniform(-START_NOISE, START_NOISE, 2)).tolist()
    mujoco.mj_resetData(m, d)
    d.qpos[:] = (sx, sy)
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)


@dataclass
class _Run:
    """What :func:`_drive` recorded: states ``(steps + 1, 4)`` (x, y, vx, vy before each step,
    then the last), the float32-rounded actions as applied, the target in effect, and how
    often a target was reached or given up."""

    states: np.ndarray
    actions: np.ndarray
    targets: np.ndarray
    reached: int
    timeouts: int


def _drive(ctl, m, d, layout, cells, rng, steps: int, nz, max_target_steps: int,
           progress) -> _Run:
    """``steps`` steps of the waypoint controller to random targets, stepping MuJoCo as
    ``PointEnv.step`` does (a hot loop: plain floats and per-chunk lists)."""
    import mujoco  # lazy: see _place_ball

    def new_target(x, y):
        cur = ctl._cell(x, y)
        while True:
            cell = cells[int(rng.integers(len(cells)))]
            if cell != cur:
                break
        cx, cy = cell_xy(layout, *cell)
        jx, jy = rng.uniform(-TARGET_NOISE, TARGET_NOISE, 2).tolist()
        ctl.set_target(x, y, cx + jx, cy + jy)

    qpos, qvel, ctrl = d.qpos, d.qvel, d.ctrl
    f32 = np.float32
    mj_step, mj_forward = mujoco.mj_step, mujoco.mj_forward
    states = np.empty((steps + 1, 4), np.float64)  # (x, y, vx, vy) before each step, then last
    actions = np.empty((steps, 2), np.float32)     # float32-rounded actions, as applied
    targets = np.empty((steps, 2), np.float64)     # target in effect
    S: list = []  # per-chunk Python lists (cheap appends), flushed into the arrays
    A: list = []
    TG: list = []
    chunk = 8192
    t0 = 0
    x, y = qpos.tolist()
    new_target(x, y)
    t_target = 0
    reached = timeouts = 0
    report = max(1, min(10_000, steps // 100))
    for t in range(steps):
        x, y = qpos.tolist()
        vx, vy = qvel.tolist()
        S.append((x, y, vx, vy))
        if ctl.reached(x, y):
            reached += 1
            new_target(x, y)
            t_target = t
        elif t - t_target >= max_target_steps:
            timeouts += 1
            new_target(x, y)
            t_target = t
        ax, ay = ctl.act(x, y, vx, vy)
        if nz is not None:
            ex, ey = nz[t]
            ax += ex
            ay += ey
            ax = 1.0 if ax > 1.0 else (-1.0 if ax < -1.0 else ax)
            ay = 1.0 if ay > 1.0 else (-1.0 if ay < -1.0 else ay)
        ax = float(f32(ax))
        ay = float(f32(ay))
        A.append((ax, ay))
        TG.append(ctl.target)
        # == PointEnv.step: clip action (done), cap velocity, one physics step
        if vx > MAX_VELOCITY or vx < -MAX_VELOCITY or vy > MAX_VELOCITY or vy < -MAX_VELOCITY:
            qvel[:] = np.clip(qvel, -MAX_VELOCITY, MAX_VELOCITY)
            mj_forward(m, d)
        ctrl[0] = ax
        ctrl[1] = ay
        mj_step(m, d)
        if len(S) == chunk:
            states[t0:t + 1], actions[t0:t + 1], targets[t0:t + 1] = S, A, TG
            S, A, TG = [], [], []
            t0 = t + 1
        if progress is not None and (t + 1) % report == 0:
            progress(t + 1, steps)
    S.append(tuple(qpos.tolist()) + tuple(qvel.tolist()))
    states[t0:] = S
    if A:
        actions[t0:], targets[t0:] = A, TG
    return _Run(states, actions, targets, reached, timeouts)


def _maze_dataset(task: MazeTask, run: _Run, seed: int, noise: float, replans: int,
                  max_target_steps: int, progress) -> Dataset:
    """The run cut into evaluation-length episodes, with the dense goal reward and the
    collection's record in the metadata."""
    steps = run.actions.shape[0]
    obs = run.states[:-1].astype(np.float32)
    nxt = run.states[1:].astype(np.float32)
    L = task.eval_steps
    timeouts_arr = np.zeros(steps, bool)
    timeouts_arr[L - 1::L] = True
    timeouts_arr[-1] = True
    meta = maze_meta(task)
    meta["collection"] = {"steps": steps, "seed": int(seed), "noise": float(noise),
                          "targets_reached": run.reached, "target_timeouts": run.timeouts,
                          "replans": replans, "max_target_steps": max_target_steps,
                          "controller": {"p_gain": P_GAIN, "d_gain": D_GAIN, "reach": REACH,
                                         "jitter": JITTER, "target_noise": TARGET_NOISE,
                                         "start_noise": START_NOISE}}
    rewards = get_task_reward("maze-dense")(obs, run.actions, nxt, meta)
    infos = {"qpos": run.states[:-1, :2].copy(), "qvel": run.states[:-1, 2:].copy(),
             "target": run.targets.astype(np.float32)}
    if progress is not None:
        progress(steps, steps)
    return Dataset(obs, run.actions, rewards, np.zeros(steps, bool), timeouts_arr, nxt, infos,
                   meta)


def maze_meta(task: MazeTask) -> dict:
    inf = float("inf")
    return {
        "name": task.name,
        "task": task.name,
        "gt_reward": "maze-dense",
        "reward": {"source": "ground-truth", "name": "maze-dense",
                   "description": "exp(-distance) to the fixed evaluation goal after each step"},
        "env_spec": maze_env_spec(task),
        "eval_env_spec": maze_eval_env_spec(task),
        "eval_episode_steps": task.eval_steps,
        "ref_min_score": task.ref_min_score,
        "ref_max_score": task.ref_max_score,
        "maze_map": list(task.layout),
        "goal": list(task.goal),
        "goal_cell": list(task.goal_cell),
        "observation_space": {"type": "box", "shape": [4], "low": [-inf] * 4,
                              "high": [inf] * 4, "names": ["x", "y", "vx", "vy"]},
        "action_space": {"type": "box", "shape": [2], "low": [-1.0, -1.0], "high": [1.0, 1.0]},
        "algorithm_name": "oprl-waypoint-controller",
        "description": (f"{task.name}: PointMaze ({task.description}) driven by a shortest-path "
                        "waypoint controller to random targets in one long run, cut into "
                        f"{task.eval_steps}-step episodes; rewards: dense exp(-distance) to the "
                        f"goal cell {task.goal_cell}"),
    }


# ---- the controller on the evaluation env ----------------------------------------------------

def controller_episode(env, seed: int, rng: np.random.Generator | None = None,
                       layout=None, paths: ShortestPaths | None = None) -> dict:
    """One episode of the controller on a gymnasium PointMaze env (through ``env.step``).

    The controller drives to the env's own goal (``desired_goal``) and stays there. Returns
    success (the env's ``info['success']``: within 0.45 of the goal) at any step, the first
    step it happened, the return and the episode length.
    """
    u = env.unwrapped
    if layout is None:
        layout = tuple("".join("#" if v == 1 else "O" for v in row) for row in u.maze.maze_map)
    rng = rng if rng is not None else np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    o = obs["observation"]
    g = obs["desired_goal"]
    ctl = WaypointController(layout, rng, paths=paths)
    ctl.set_target(float(o[0]), float(o[1]), float(g[0]), float(g[1]))
    ret, first, t = 0.0, None, 0
    while True:
        ax, ay = ctl.act(*(float(v) for v in o))
        obs, r, term, trunc, info = env.step(np.array([ax, ay], np.float32))
        o = obs["observation"]
        ret += float(r)
        t += 1
        if first is None and info.get("success"):
            first = t
        if term or trunc:
            break
    return {"success": first is not None, "steps_to_goal": first, "return": ret, "steps": t}
