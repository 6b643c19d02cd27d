"""Environment families: how a dataset of each kind is collected, drawn and evaluated.

A family is the kind of environment a dataset comes from. `oprl collect` records it in the
dataset's metadata (``meta["family"]``); `oprl render` picks its renderer from it and `oprl eval`
reports a success rate for the families that have a goal. A dataset written before the field
existed (or made elsewhere) gets its family guessed from its names, env id and arrays as
before (:func:`guess_family`).

===========  ===============================  ==========  ===============================
family       collected by                     renderer    eval
===========  ===============================  ==========  ===============================
``maze``     :func:`oprl_cli.envs.maze        ``maze``    return, success rate (``goal``)
             .collect_maze`
``mujoco``   :func:`oprl_cli.envs             ``mujoco``  return
             .mujoco_random.collect_mujoco`
``cartpole`` :func:`oprl_cli.envs.cartpole    ``cartpole`` return
             .collect_cartpole`
``generic``  (foreign datasets only)          ``plot``    return
===========  ===============================  ==========  ===============================

Pure data: no gymnasium import until a collector runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from oprl_cli.envs.maze import collect_maze
from oprl_cli.envs.mujoco_random import collect_mujoco
from oprl_cli.envs.tasks import MAZES, MUJOCO_TASKS, TASKS
from oprl_cli.registry import Registry

CollectFn = Callable[..., object]  # (name, steps, seed=, noise=, progress=) -> Dataset


@dataclass(frozen=True)
class EnvFamily:
    """One environment family.

    ``collect``: ``"module:function"`` (or the function) making the dataset of a collectable
    name, ``fn(name, steps, *, seed, noise, progress) -> Dataset``; None for families oprl only
    reads. ``renderer``: the :func:`oprl_cli.render.renderer_for` kind. ``success``: whether
    evaluation reports the rate of episodes that came within the success radius of
    ``meta["goal"]``. ``noise``: whether `collect --noise` applies.
    """

    name: str
    renderer: str
    collect: str | CollectFn | None = None
    success: bool = False
    noise: bool = False
    description: str = ""

    def collector(self) -> CollectFn:
        fn = self.collect
        if isinstance(fn, str):
            from oprl_cli.registry import _import_target

            fn = _import_target(fn)
        if fn is None:
            from oprl_cli.errors import OprlError

            raise OprlError(f"environment family '{self.name}' has no collector")
        return fn


def _collect_maze(name, steps, *, seed=0, noise=0.0, progress=None):
    return collect_maze(MAZES[name], steps, seed=seed, noise=float(noise), progress=progress)


def _collect_mujoco(name, steps, *, seed=0, noise=0.0, progress=None):
    return collect_mujoco(MUJOCO_TASKS[name], steps, seed=seed, progress=progress)


def _collect_cartpole(name, steps, *, seed=0, noise=0.0, progress=None):
    # lazy: envs.cartpole defines a gymnasium Env, and gymnasium takes ~0.4 s to import
    from oprl_cli.envs.cartpole import collect_cartpole

    angle = TASKS[name].extra.get("angle", "raw") if name in TASKS else "raw"
    return collect_cartpole(steps, seed=seed, progress=progress, angle=angle)


FAMILIES: dict[str, EnvFamily] = {f.name: f for f in [
    EnvFamily("maze", "maze", _collect_maze, success=True, noise=True,
              description="PointMaze / maze2d: a ball driven to a goal"),
    EnvFamily("mujoco", "mujoco", _collect_mujoco,
              description="MuJoCo locomotion (HalfCheetah, Hopper, ...)"),
    EnvFamily("cartpole", "cartpole", _collect_cartpole,
              description="CartPole without termination"),
    EnvFamily("generic", "plot", None, description="anything else"),
]}

#: name -> :class:`EnvFamily`
FAMILY_REGISTRY = Registry("environment family", None, FAMILIES)

_MUJOCO_NAMES = ("cheetah", "hopper", "walker", "ant", "swimmer", "humanoid")


def guess_family(meta: dict | None, infos: dict | None = None) -> str:
    """The family of a dataset that does not record one, from its names and env id."""
    meta = meta or {}
    name = " ".join(str(meta.get(k, "")) for k in ("task", "name", "minari_id")).lower()
    spec = meta.get("env_spec") or {}
    env_id = str(spec.get("id", "")).lower() if isinstance(spec, dict) else ""
    if meta.get("maze_map") or "maze" in name or "maze" in env_id:
        return "maze"
    if "cartpole" in name or "cartpole" in env_id:
        return "cartpole"
    if ("qpos" in (infos or {}) and spec) or any(k in name or k in env_id
                                                 for k in _MUJOCO_NAMES):
        return "mujoco"
    return "generic"


def recorded_family(meta: dict | None) -> EnvFamily | None:
    """The family the metadata records (``meta["family"]``), None when it records none (or
    one unknown here)."""
    name = (meta or {}).get("family")
    if isinstance(name, str) and name in FAMILY_REGISTRY:
        return FAMILY_REGISTRY.get(name)
    return None


def family_of(meta: dict | None, infos: dict | None = None) -> EnvFamily:
    """The dataset's family: the recorded one, else :func:`guess_family`."""
    return recorded_family(meta) or FAMILY_REGISTRY.get(guess_family(meta, infos))
