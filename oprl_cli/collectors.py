"""Make D4RL-equivalent datasets locally: the Python API behind `oprl collect NAME`.

>>> from oprl_cli.collectors import collect, COLLECTORS
>>> ds = collect("maze2d-umaze", steps=3000, seed=0)     # a formats.dataset.Dataset
>>> sorted(COLLECTORS)                                     # the names

Names (details in each collector's module):

* ``maze2d-umaze``, ``maze2d-medium``, ``maze2d-large``, ``maze2d-open``
  (:mod:`oprl_cli.envs.maze`): a shortest-path waypoint controller drives the PointMaze ball
  to random targets in one long run (1,000,000 steps by default), cut into evaluation-length
  episodes; dense ground-truth reward to the fixed evaluation goal; ``noise`` adds Gaussian
  action noise (sd; Minari's pointmaze v2 data used 0.5; default 0, as the bare controller).
* ``halfcheetah-random``, ``hopper-random`` (:mod:`oprl_cli.envs.mujoco_random`): uniform
  random actions, 1,000,000 steps, episodes of at most 1,000 steps, the env's reward.
* ``cartpole-free`` (:mod:`oprl_cli.envs.cartpole`): 1,000 uniformly random trajectories of
  exactly 200 steps of CartPole without termination (``steps`` counts steps: 200,000);
  ``cartpole-free-wrapped``: the same with the observation's theta wrapped to [-pi, pi).

The same ``seed`` gives identical arrays, byte for byte: every random choice is drawn from a
``numpy.random.Generator`` seeded with it.
"""

from __future__ import annotations

from typing import Callable

from oprl_cli.envs.families import FAMILY_REGISTRY
from oprl_cli.envs.tasks import TASKS, TaskInfo
from oprl_cli.errors import OprlError

#: name -> what it makes (family, default number of steps, ground-truth reward, ...)
COLLECTORS: dict[str, TaskInfo] = dict(TASKS)

DEFAULT_NOISE = 0.0

ProgressFn = Callable[[int, int], None]  # progress(steps_done, steps_total)


def collect(name: str, steps: int | None = None, seed: int = 0, noise: float = DEFAULT_NOISE,
            progress: ProgressFn | None = None):
    """Make the dataset ``name``; returns a :class:`oprl_cli.formats.dataset.Dataset`.

    ``steps`` defaults to the name's own size (``COLLECTORS[name].default_steps``); ``noise``
    (Gaussian action noise sd) applies to the mazes only. ``progress(done, total)`` is called
    now and then with the number of steps simulated.
    """
    info = COLLECTORS.get(name)
    if info is None:
        raise OprlError(f"unknown dataset name '{name}'; choose one of: "
                        f"{', '.join(COLLECTORS)}")
    n = info.default_steps if steps is None else int(steps)
    if n <= 0:
        raise OprlError(f"--steps must be positive, got {n}")
    if int(seed) < 0:
        raise OprlError(f"--seed must be >= 0, got {seed}")
    family = FAMILY_REGISTRY.get(info.family)
    if noise and not family.noise:
        raise OprlError(f"--noise applies only to the maze2d-* datasets, not to {name} "
                        "(its policy is already uniformly random)")
    ds = family.collector()(name, n, seed=seed, noise=float(noise), progress=progress)
    ds.meta["family"] = family.name  # render and eval dispatch on it
    return ds
