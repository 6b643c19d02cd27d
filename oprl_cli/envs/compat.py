"""Narrow runtime fixes for third-party environments, applied when an environment is built.

FrankaKitchen-v1 (gymnasium-robotics 1.4.2) with mujoco >= 3.12: ``gymnasium_robotics.utils.
mujoco_utils`` asserts ``joint_type in (mjJNT_HINGE, mjJNT_SLIDE)`` where ``joint_type`` is a
numpy integer read from ``model.jnt_type``. MuJoCo's enums stopped matching numpy integers
inside ``in`` (``==`` still holds), so every hinge or slide joint fails the assertion and the
kitchen cannot even reset. :func:`fix_robotics_joint_types` replaces the four joint accessors of
that module (``get/set_joint_qpos/qvel``) with copies that compare ``int(joint_type)``; it does
nothing when the check works (mujoco < 3.12 or a fixed gymnasium-robotics), and edits no file.

The mazes (PointMaze, AntMaze; gymnasium-robotics 1.4.2): ``Maze.make_maze`` writes the maze's
MuJoCo XML to ``<tempdir>/ant_maze<time>.xml``, i.e. beside its ``TemporaryDirectory``, not in
it, so the file outlives the directory and every environment built leaves one behind (a sweep
of evaluations left hundreds in /tmp). :func:`drop_maze_xml` deletes that file once the
environment is built: MuJoCo has parsed it into the model by then, and neither ``reset`` nor
rendering reads it again. Environments that other libraries build inside their own functions
(Minari's ``create_dataset_from_buffers`` makes the env and the eval env from their specs, so
every maze dataset written as Minari left two) are out of reach of :func:`drop_maze_xml`: run
such calls inside :func:`oprl_cli.paths.maze_xml_sandbox`, which points :mod:`tempfile` at a
private folder for the call and removes that folder after it.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np

_FIXED = False
#: the replaced accessors, by name (kept for tests and for anyone who wants them back)
ORIGINAL: dict = {}

# (qpos width, qvel width) of each joint type: free, ball, slide, hinge
_QPOS = {0: 7, 1: 4, 2: 1, 3: 1}
_QVEL = {0: 6, 1: 3, 2: 1, 3: 1}


def joint_check_broken() -> bool:
    """True when ``numpy_int in (mjJNT_HINGE, mjJNT_SLIDE)`` is False for a hinge joint."""
    import mujoco

    hinge = mujoco.mjtJoint.mjJNT_HINGE
    return np.int32(int(hinge)) not in (hinge, mujoco.mjtJoint.mjJNT_SLIDE)


def _joint(model, name: str, widths: dict, adr) -> tuple[int, int]:
    import mujoco

    joint_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
    assert joint_id != -1, f"Joint with name '{name}' is not part of the model!"
    start = int(adr[joint_id])
    return start, start + widths[int(model.jnt_type[joint_id])]


def _set(model, data, name, value, qvel: bool) -> None:
    s, e = _joint(model, name, _QVEL if qvel else _QPOS,
                  model.jnt_dofadr if qvel else model.jnt_qposadr)
    value = np.array(value)
    if e - s > 1:
        assert value.shape == (e - s,), f"Value has incorrect shape {name}: {value}"
    (data.qvel if qvel else data.qpos)[s:e] = value


def set_joint_qpos(model, data, name, value):
    _set(model, data, name, value, qvel=False)


def set_joint_qvel(model, data, name, value):
    _set(model, data, name, value, qvel=True)


def get_joint_qpos(model, data, name):
    s, e = _joint(model, name, _QPOS, model.jnt_qposadr)
    return data.qpos[s:e].copy()


def get_joint_qvel(model, data, name):
    # gymnasium-robotics reads 4 velocities for a ball joint here (3 are right); keep its width
    s, e = _joint(model, name, {**_QVEL, 1: 4}, model.jnt_dofadr)
    return data.qvel[s:e].copy()


def fix_robotics_joint_types() -> bool:
    """Install the fixed joint accessors when needed (idempotent); True when installed."""
    global _FIXED
    if _FIXED:
        return True
    try:
        from gymnasium_robotics.utils import mujoco_utils
    except ImportError:
        return False
    if not joint_check_broken():
        return False
    for f in (set_joint_qpos, set_joint_qvel, get_joint_qpos, get_joint_qvel):
        ORIGINAL[f.__name__] = getattr(mujoco_utils, f.__name__)
        setattr(mujoco_utils, f.__name__, f)
    _FIXED = True
    return True


def drop_maze_xml(env):
    """Delete the maze XML that gymnasium-robotics left in the temp folder for ``env``.

    Only a file named ``ant_maze*.xml`` directly in :func:`tempfile.gettempdir` and recorded as
    the env's ``tmp_xml_file_path`` is removed; any other env is returned untouched. Returns
    ``env``.
    """
    path = getattr(getattr(env, "unwrapped", env), "tmp_xml_file_path", None)
    if isinstance(path, str):
        name = os.path.basename(path)
        folder = os.path.realpath(os.path.dirname(path))
        if (name.startswith("ant_maze") and name.endswith(".xml")
                and folder == os.path.realpath(tempfile.gettempdir())):
            try:
                os.remove(path)
            except OSError:
                pass  # already gone (another process's cleanup) or not ours to remove
    return env


