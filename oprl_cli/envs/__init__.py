"""Environments, tasks and data collectors behind `oprl collect` and evaluation.

* :mod:`oprl_cli.envs.tasks` - the registry: maze layouts, env specs, episode lengths, D4RL
  reference scores (pure data, no gymnasium import);
* :mod:`oprl_cli.envs.maze` - shortest-path waypoint controller and the fast PointMaze collector;
* :mod:`oprl_cli.envs.mujoco_random` - random-policy HalfCheetah / Hopper data;
* :mod:`oprl_cli.envs.cartpole` - CartPole without termination (``oprl/CartPoleFree-v0``);
* :mod:`oprl_cli.envs.task_rewards` - task rewards (``TASK_REWARDS``, ``TASK_REGISTRY``);
* :mod:`oprl_cli.envs.make` - ``make_env``, the one way an environment is built.
"""

from __future__ import annotations

import contextlib
import io
import sys
import warnings

from oprl_cli.envs.tasks import CARTPOLE_ENTRY_POINT, CARTPOLE_ID, CARTPOLE_STEPS


def quiet_import_robotics():
    """Import ``gymnasium_robotics`` (registering its envs) without its import-time noise.

    gymnasium-robotics 1.4.2 prints an Adroit notice straight to stderr when imported and
    some of its modules raise deprecation warnings; every oprl import of it goes through here.
    """
    mod = sys.modules.get("gymnasium_robotics")
    if mod is not None:
        return mod
    with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
        warnings.simplefilter("ignore")
        import gymnasium_robotics as mod  # noqa: F401 - registers PointMaze etc.
    return mod


_MUJOCO_NOISE = ("compiler attribute 'settotalmass' is deprecated",)


def quiet_mujoco() -> None:
    """Route MuJoCo's warnings through Python: drop known deprecation noise, print the rest.

    MuJoCo's default handler prints and also appends to ``MUJOCO_LOG.TXT`` in the current
    folder; a command-line tool should not leave such files behind. HalfCheetah-v5's XML
    triggers a ``settotalmass`` deprecation warning at every compile. A handler someone else
    installed is left alone.
    """
    import mujoco

    if mujoco.get_mju_user_warning() is not None:
        return

    def _warn(msg: str) -> None:
        if not any(n in msg for n in _MUJOCO_NOISE):
            sys.stderr.write(f"MuJoCo warning: {msg.strip()}\n")

    mujoco.set_mju_user_warning(_warn)


def register_oprl_envs() -> None:
    """Register oprl's own environments with gymnasium (idempotent).

    Called by :func:`oprl_cli.envs.make.make_env` and when :mod:`oprl_cli.envs.cartpole` is
    imported (not at package import, which stays free of gymnasium so that the CLI starts
    fast). Specs written by oprl carry the entry point, so Minari needs no registration.
    """
    import gymnasium as gym

    if CARTPOLE_ID not in gym.registry:
        gym.register(id=CARTPOLE_ID, entry_point=CARTPOLE_ENTRY_POINT,
                     max_episode_steps=CARTPOLE_STEPS, kwargs={"task": "cartpole-balance"})

