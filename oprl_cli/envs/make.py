"""`make_env`: the one way oprl builds a gymnasium environment (collection, evaluation,
rendering), from a dataset's recorded spec or from a gymnasium id."""

from __future__ import annotations

import json
import warnings

from oprl_cli.envs import quiet_import_robotics, quiet_mujoco, register_oprl_envs
from oprl_cli.envs.compat import drop_maze_xml, fix_robotics_joint_types
from oprl_cli.errors import OprlError


def make_env(spec=None, env_id: str | None = None, *, max_episode_steps: int | None = None,
             **overrides):
    """A gymnasium env from a dataset's ``env_spec`` / ``eval_env_spec`` (dict, JSON or id), or
    from the gymnasium id ``env_id`` (``oprl eval --env``), which wins when both are given.

    ``overrides`` replace entries of the spec's kwargs (e.g. ``render_mode="rgb_array"``,
    ``task="cartpole-windmill-cw"``). gymnasium-robotics is imported quietly and oprl's own
    envs are registered first. The spec's ``max_episode_steps`` (the evaluation length)
    applies; ``max_episode_steps`` replaces an id's registered time limit.
    """
    # lazy: gymnasium (and the robotics and MuJoCo modules it pulls in) is slow to import;
    # code that only lists tasks or reads files must not pay for it
    import gymnasium as gym
    from gymnasium.envs.registration import EnvSpec

    quiet_import_robotics()
    quiet_mujoco()
    register_oprl_envs()
    fix_robotics_joint_types()  # FrankaKitchen-v1 under mujoco >= 3.12 (see envs/compat.py)
    if env_id is not None:
        limit = {} if max_episode_steps is None else {"max_episode_steps": max_episode_steps}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                return drop_maze_xml(gym.make(env_id, **limit))
            except Exception as e:  # noqa: BLE001 - gymnasium raises many kinds
                raise OprlError(f"--env {env_id}: gymnasium cannot make it "
                                f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})"
                                "; check the id (e.g. PointMaze_UMaze-v3)") from e
    if spec is None:
        raise OprlError("no environment spec: the dataset does not record its environment; "
                        "re-create it with `oprl collect` or pass an env id")
    if isinstance(spec, str):
        s = spec.strip()
        spec = json.loads(s) if s.startswith("{") else {"id": s}
    if isinstance(spec, EnvSpec):
        spec = json.loads(spec.to_json())
    if not isinstance(spec, dict) or not spec.get("id"):
        raise OprlError(f"bad environment spec {spec!r}: expected a gymnasium EnvSpec dict with "
                        "an 'id'")
    if max_episode_steps is not None:
        spec = dict(spec, max_episode_steps=max_episode_steps)
    kwargs = dict(spec.get("kwargs") or {})
    kwargs.update(overrides)
    entry = spec.get("entry_point")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            if entry is None:
                return drop_maze_xml(gym.make(
                    spec["id"], max_episode_steps=spec.get("max_episode_steps"), **kwargs))
            es = EnvSpec(id=spec["id"], entry_point=entry,
                         max_episode_steps=spec.get("max_episode_steps"),
                         order_enforce=spec.get("order_enforce", True),
                         disable_env_checker=spec.get("disable_env_checker", False),
                         kwargs=kwargs)
            return drop_maze_xml(gym.make(es))
        except OprlError:
            raise
        except Exception as e:  # noqa: BLE001 - gymnasium raises many kinds
            raise OprlError(f"cannot make environment '{spec['id']}': {type(e).__name__}: "
                            f"{e}") from e
