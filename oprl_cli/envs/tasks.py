"""Task registry: what `oprl collect NAME` makes and how each task is evaluated.

Pure data and arithmetic (no gymnasium import): maze layouts, goal cells, cell-centre maths,
environment specs (as gymnasium ``EnvSpec`` JSON dicts) for the data and for evaluation,
evaluation episode lengths and D4RL reference scores.

Maze coordinates are Gymnasium-Robotics' (centred on the maze, y up), not D4RL's: for a map
``W`` cells wide and ``H`` high (``maze_size_scaling`` 1) the centre of cell (row, col) is
``x = (col + 0.5) - W / 2``, ``y = H / 2 - (row + 0.5)``.

Episode lengths. The maze data is one long controller run cut into episodes of the
*evaluation* length (U-maze 300, medium 600, large 800, open 150). D4RL's reference scores
(used to normalise returns) are returns over episodes of exactly these lengths, so a dataset
episode's return, an evaluation episode's return and the reference scores all live on one
scale, and a policy trained on the data sees the horizon it is evaluated on. Open uses D4RL's
150 (Gymnasium-Robotics registers 300) because its reference scores were measured with 150.

Reference scores are D4RL's *dense* ones (maze2d-*-dense-v1), because our maze rewards are the
dense ``exp(-distance)`` to the goal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from oprl_cli.errors import OprlError

# ---- mazes -----------------------------------------------------------------------------------

WALL, FREE, GOAL = "#", "O", "G"


@dataclass(frozen=True)
class MazeTask:
    """One maze: layout ('#' wall, 'O' free, 'G' the fixed evaluation goal, also free)."""

    name: str                    # e.g. "maze2d-umaze"
    layout: tuple[str, ...]
    gym_id: str                  # Gymnasium-Robotics id of the dense variant
    eval_steps: int              # evaluation episode length (and dataset episode length)
    ref_min_score: float         # D4RL dense reference scores
    ref_max_score: float
    description: str = ""

    @property
    def height(self) -> int:
        return len(self.layout)

    @property
    def width(self) -> int:
        return len(self.layout[0])

    @property
    def goal_cell(self) -> tuple[int, int]:
        for r, row in enumerate(self.layout):
            c = row.find(GOAL)
            if c >= 0:
                return (r, c)
        raise ValueError(f"{self.name}: layout has no goal cell")

    @property
    def goal(self) -> tuple[float, float]:
        """(x, y) of the fixed evaluation goal (the goal cell's centre)."""
        return cell_xy(self.layout, *self.goal_cell)

    def free_cells(self) -> list[tuple[int, int]]:
        return free_cells(self.layout)

    def maze_map(self, with_goal: bool = True) -> list[list[int | str]]:
        """Gymnasium-Robotics ``maze_map``: 1 wall, 0 free, 'g' the goal cell (if with_goal)."""
        return [[1 if ch == WALL else ("g" if (ch == GOAL and with_goal) else 0) for ch in row]
                for row in self.layout]


def free_cells(layout) -> list[tuple[int, int]]:
    """All non-wall cells (row, col), row-major."""
    return [(r, c) for r, row in enumerate(layout) for c, ch in enumerate(row) if ch != WALL]


def cell_xy(layout, row: int, col: int) -> tuple[float, float]:
    """Centre (x, y) of cell (row, col) in Gymnasium-Robotics coordinates."""
    H, W = len(layout), len(layout[0])
    return ((col + 0.5) - W / 2.0, H / 2.0 - (row + 0.5))


def xy_cell(layout, x: float, y: float) -> tuple[int, int]:
    """Cell (row, col) containing the point (x, y)."""
    H, W = len(layout), len(layout[0])
    return (int(math.floor(H / 2.0 - y)), int(math.floor(x + W / 2.0)))


def xy_cells(layout, x, y):
    """:func:`xy_cell` of arrays of points: (rows, cols) as int64 arrays, clipped to the
    layout (a point just outside the maze gets its border cell)."""

    H, W = len(layout), len(layout[0])
    r = np.floor(H / 2.0 - np.asarray(y, np.float64)).astype(np.int64)
    c = np.floor(np.asarray(x, np.float64) + W / 2.0).astype(np.int64)
    return np.clip(r, 0, H - 1), np.clip(c, 0, W - 1)


MAZES: dict[str, MazeTask] = {
    m.name: m for m in [
        MazeTask("maze2d-umaze", ("#####", "#GOO#", "###O#", "#OOO#", "#####"),
                 "PointMaze_UMazeDense-v3", 300, 68.54, 193.66,
                 "U-shaped maze, 7 free cells"),
        MazeTask("maze2d-medium", ("########", "#OO##OO#", "#OO#OOO#", "##OOO###", "#OO#OOO#",
                                   "#O#OO#O#", "#OOO#OG#", "########"),
                 "PointMaze_MediumDense-v3", 600, 44.26, 297.46, "8x8 maze"),
        MazeTask("maze2d-large", ("############", "#OOOO#OOOOO#", "#O##O#O#O#O#",
                                  "#OOOOOO#OOO#", "#O####O###O#", "#OO#O#OOOOO#",
                                  "##O#O#O#O###", "#OO#OOO#OGO#", "############"),
                 "PointMaze_LargeDense-v3", 800, 30.57, 303.49, "9x12 maze"),
        MazeTask("maze2d-open", ("#######", "#OOOOO#", "#OOGOO#", "#OOOOO#", "#######"),
                 "PointMaze_OpenDense-v3", 150, 11.18, 27.17, "open 3x5 arena"),
    ]
}

def goal_of(meta: dict):
    """The maze goal ``(x, y)`` a dataset's metadata records, as float64; OprlError without."""
    g = (meta or {}).get("goal")
    if g is None or len(g) != 2:
        raise OprlError("this reward needs the maze goal (x, y) in the dataset metadata "
                        "('goal'); re-create the dataset with `oprl collect maze2d-...`")
    return np.asarray(g, np.float64)


def normalize_map(m) -> list[str]:
    """A maze map as strings: '#' wall, 'G' goal, 'O' free (accepts Gymnasium's int lists)."""
    rows = []
    for row in m:
        if isinstance(row, str):
            rows.append(row)
            continue
        s = ""
        for c in row:
            c = str(c)
            s += "#" if c in ("1", "#") else ("G" if c.lower() == "g" else "O")
        rows.append(s)
    if not rows or len({len(r) for r in rows}) != 1:
        raise OprlError("the dataset's maze_map is not a rectangle of cells; re-collect the "
                        "dataset with `oprl collect`")
    return rows


def maze_map_for(meta: dict) -> list[str] | None:
    """A dataset's maze layout: its ``meta["maze_map"]``, else the D4RL / Gymnasium-Robotics
    layout its name gives (umaze, medium, large, open); None for other data."""
    m = meta.get("maze_map")
    if m:
        return normalize_map(m)
    name = f"{meta.get('task', '')} {meta.get('name', '')} {meta.get('minari_id', '')}".lower()
    for key in ("umaze", "medium", "large", "open"):
        if key in name:
            return list(MAZES[f"maze2d-{key}"].layout)
    return None


MAZE_ENTRY_POINT = "gymnasium_robotics.envs.maze.point_maze:PointMazeEnv"


def spec_dict(id: str, entry_point: str, kwargs: dict, max_episode_steps: int | None) -> dict:
    """A gymnasium ``EnvSpec`` as a JSON dict (the shape ``EnvSpec.to_json`` produces)."""
    return {"id": id, "entry_point": entry_point, "reward_threshold": None,
            "nondeterministic": False, "max_episode_steps": max_episode_steps,
            "order_enforce": True, "disable_env_checker": False, "kwargs": kwargs,
            "additional_wrappers": [], "vector_entry_point": None}


def maze_env_spec(m: MazeTask) -> dict:
    """The environment the maze data comes from: random targets, never reset, no fixed goal."""
    return spec_dict(m.gym_id, MAZE_ENTRY_POINT,
                     {"maze_map": m.maze_map(with_goal=False), "reward_type": "dense",
                      "continuing_task": True, "reset_target": True}, m.eval_steps)


def maze_eval_env_spec(m: MazeTask) -> dict:
    """The evaluation env: goal fixed in the 'g' cell, random start cell, eval-length episodes.

    Gymnasium-Robotics adds uniform noise of up to 0.25 to the goal and start positions at
    every reset; the dataset's rewards use the goal cell's exact centre.
    """
    return spec_dict(m.gym_id, MAZE_ENTRY_POINT,
                     {"maze_map": m.maze_map(with_goal=True), "reward_type": "dense",
                      "continuing_task": True, "reset_target": False}, m.eval_steps)


# ---- MuJoCo locomotion -------------------------------------------------------------------------

@dataclass(frozen=True)
class MujocoTask:
    name: str
    gym_id: str
    entry_point: str
    max_episode_steps: int
    ref_min_score: float
    ref_max_score: float
    description: str = ""


MUJOCO_TASKS: dict[str, MujocoTask] = {
    t.name: t for t in [
        MujocoTask("halfcheetah-random", "HalfCheetah-v5",
                   "gymnasium.envs.mujoco.half_cheetah_v5:HalfCheetahEnv", 1000, -280.18, 12135.0,
                   "HalfCheetah-v5 under a uniform random policy"),
        MujocoTask("hopper-random", "Hopper-v5", "gymnasium.envs.mujoco.hopper_v5:HopperEnv",
                   1000, -20.27, 3234.3, "Hopper-v5 under a uniform random policy"),
    ]
}


def mujoco_env_spec(t: MujocoTask) -> dict:
    return spec_dict(t.gym_id, t.entry_point, {}, t.max_episode_steps)


# ---- CartPole without termination ---------------------------------------------------------------

CARTPOLE_ID = "oprl/CartPoleFree-v0"
CARTPOLE_ENTRY_POINT = "oprl_cli.envs.cartpole:CartPoleFreeEnv"
CARTPOLE_STEPS = 200          # every trajectory is exactly this long (data and evaluation)
CARTPOLE_TRAJECTORIES = 1000  # the paper's dataset size


CARTPOLE_ANGLES = ("raw", "wrapped")  # the observation's theta: as integrated, or in [-pi, pi)


def cartpole_env_spec(task: str = "cartpole-balance", angle: str = "raw") -> dict:
    kwargs = {"task": task} if angle == "raw" else {"task": task, "angle": angle}
    return spec_dict(CARTPOLE_ID, CARTPOLE_ENTRY_POINT, kwargs, CARTPOLE_STEPS)


# ---- the registry of collectable names -----------------------------------------------------------

@dataclass(frozen=True)
class TaskInfo:
    """What `oprl collect NAME` knows about NAME."""

    name: str
    family: str            # "maze", "mujoco" or "cartpole"
    default_steps: int
    gt_reward: str         # name of the reward in `rewards` (a TASK_REWARDS name or "env")
    eval_episode_steps: int
    description: str
    extra: dict = field(default_factory=dict)


def _infos() -> dict[str, TaskInfo]:
    out = {}
    for m in MAZES.values():
        out[m.name] = TaskInfo(m.name, "maze", 1_000_000, "maze-dense", m.eval_steps,
                               f"PointMaze {m.description}: waypoint controller to random "
                               "targets, one long run cut into evaluation-length episodes")
    for t in MUJOCO_TASKS.values():
        out[t.name] = TaskInfo(t.name, "mujoco", 1_000_000, "env", t.max_episode_steps,
                               t.description + f", episodes of at most {t.max_episode_steps} "
                               "steps")
    out["cartpole-free"] = TaskInfo(
        "cartpole-free", "cartpole", CARTPOLE_TRAJECTORIES * CARTPOLE_STEPS, "cartpole-balance",
        CARTPOLE_STEPS, f"CartPole without termination: {CARTPOLE_TRAJECTORIES} random "
        f"trajectories of exactly {CARTPOLE_STEPS} steps")
    out["cartpole-free-wrapped"] = TaskInfo(
        "cartpole-free-wrapped", "cartpole", CARTPOLE_TRAJECTORIES * CARTPOLE_STEPS,
        "cartpole-balance", CARTPOLE_STEPS, "cartpole-free with the observation's theta "
        "wrapped to [-pi, pi) (the same trajectories for the same seed), so that a learnt reward "
        "or policy sees a pole that has swung round as upright again", {"angle": "wrapped"})
    return out


TASKS: dict[str, TaskInfo] = _infos()
