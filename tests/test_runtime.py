"""Process settings come from one call, oprl_cli.runtime.configure(), made by main(); importing
oprl changes nothing; the MuJoCo GL platform falls back from EGL to OSMesa when EGL is missing."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from conftest import ROOT
from oprl_cli import runtime

SETTINGS_VARS = ("OMP_WAIT_POLICY", "MUJOCO_GL", "PYOPENGL_PLATFORM", "OPRL_THREADS")


def run_py(code: str, **env) -> dict:
    """Run ``code`` in a fresh interpreter without oprl's settings in its environment; it
    prints one JSON object as its last line."""
    e = {k: v for k, v in os.environ.items() if k not in SETTINGS_VARS}
    e.update(env)
    e["PYTHONPATH"] = os.pathsep.join([str(ROOT), e.get("PYTHONPATH", "")])
    p = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                       text=True, env=e, cwd=ROOT, timeout=300)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_importing_oprl_changes_no_process_setting():
    out = run_py("""
        import json, os, sys
        import oprl_cli, oprl_cli.cli, oprl_cli.render, oprl_cli.interactive, oprl_cli.cli.render
        print(json.dumps({"env": {k: os.environ.get(k) for k in
                                  ("OMP_WAIT_POLICY", "MUJOCO_GL", "PYOPENGL_PLATFORM")},
                          "torch": "torch" in sys.modules}))
    """)
    assert out == {"env": {"OMP_WAIT_POLICY": None, "MUJOCO_GL": None,
                           "PYOPENGL_PLATFORM": None}, "torch": False}


def test_main_configures_the_process_once_before_torch():
    out = run_py("""
        import json, os, sys
        from oprl_cli import runtime
        from oprl_cli.cli import main
        calls = []
        real = runtime.configure
        runtime.configure = lambda **kw: calls.append(kw) or real(**kw)
        try:
            main(["--version"])
        except SystemExit:
            pass
        s = runtime.settings()
        print(json.dumps({"calls": len(calls), "omp": os.environ.get("OMP_WAIT_POLICY"),
                          "effective": s.omp_wait_policy_effective,
                          "gl": os.environ.get("MUJOCO_GL"), "chosen": s.mujoco_gl}))
    """)
    assert out["calls"] == 1
    assert out["omp"] == "PASSIVE" and out["effective"] is True
    assert out["gl"] == out["chosen"]
    if runtime._loads(runtime.EGL_LIBRARIES):
        assert out["gl"] == "egl"


def test_user_choices_win():
    out = run_py("""
        import json, os
        from oprl_cli import runtime
        s = runtime.configure(threads=1)
        import torch
        n = runtime.apply_torch_threads()
        print(json.dumps({"omp": os.environ["OMP_WAIT_POLICY"], "gl": s.mujoco_gl,
                          "reason": s.mujoco_gl_reason, "threads": n}))
    """, OMP_WAIT_POLICY="ACTIVE", MUJOCO_GL="osmesa")
    assert out == {"omp": "ACTIVE", "gl": "osmesa", "reason": "MUJOCO_GL set in the environment",
                   "threads": 1}


def test_threads_from_oprl_threads_applied_lazily():
    out = run_py("""
        import json, sys
        from oprl_cli import runtime
        s = runtime.configure()
        before = "torch" in sys.modules
        from oprl_cli.reward.model import configure_threads
        print(json.dumps({"threads": s.threads, "torch_before": before,
                          "applied": configure_threads()}))
    """, OPRL_THREADS="1")
    assert out == {"threads": 1, "torch_before": False, "applied": 1}


def test_choose_gl_falls_back_in_order(monkeypatch):
    monkeypatch.setattr(runtime, "EGL_LIBRARIES", ("libEGL-oprl-missing.so.1",))
    monkeypatch.setattr(runtime, "OSMESA_LIBRARIES", ("libOSMesa-oprl-missing.so",))
    gl, why = runtime.choose_gl({})
    assert gl is None and "libosmesa6" in why
    monkeypatch.setattr(runtime, "OSMESA_LIBRARIES", ("libc.so.6",))  # loads anywhere on Linux
    gl, why = runtime.choose_gl({})
    assert gl == "osmesa" and "no EGL library" in why
    monkeypatch.setattr(runtime, "EGL_LIBRARIES", ("libc.so.6",))
    assert runtime.choose_gl({})[0] == "egl"
    assert runtime.choose_gl({"MUJOCO_GL": "glfw"})[0] == "glfw"


def test_renders_mujoco_with_osmesa_when_egl_is_missing():
    """EGL made unloadable in a fresh process: main() picks OSMesa and a HalfCheetah frame is
    drawn with it; without OSMesa either, rendering stops with a one-line OprlError."""
    out = run_py("""
        import json, os
        import numpy as np
        from oprl_cli import runtime
        runtime.EGL_LIBRARIES = ("libEGL-oprl-missing.so.1",)
        from oprl_cli.cli import main
        try:
            main(["--version"])
        except SystemExit:
            pass
        import gymnasium as gym
        from oprl_cli.errors import OprlError
        from oprl_cli.formats.dataset_type import Dataset
        from oprl_cli.render import renderer_for
        env = gym.make("HalfCheetah-v5")
        env.reset(seed=0)
        un = env.unwrapped
        qp, qv, obs = [], [], []
        for _ in range(5):
            obs.append(un._get_obs())
            qp.append(un.data.qpos.copy())
            qv.append(un.data.qvel.copy())
            env.step(np.zeros(6, np.float32))
        T = len(obs)
        obs = np.array(obs, np.float32)
        ds = Dataset(obs, np.zeros((T, 6), np.float32), np.zeros(T, np.float32), np.zeros(T, bool),
                     np.r_[np.zeros(T - 1, bool), True], obs,
                     {"qpos": np.array(qp), "qvel": np.array(qv)},
                     {"task": "halfcheetah-random",
                      "env_spec": {"id": "HalfCheetah-v5", "kwargs": {}}})
        res = {"gl": os.environ.get("MUJOCO_GL"), "pyopengl": os.environ.get("PYOPENGL_PLATFORM")}
        try:
            f = np.asarray(renderer_for(ds, 48).frames(0, 2)[1])
            res.update(shape=list(f.shape), colours=int(len(np.unique(f.reshape(-1, f.shape[-1]),
                                                                      axis=0))))
        except OprlError as e:
            res["error"] = str(e)
        print(json.dumps(res))
    """)
    if runtime._loads(runtime.OSMESA_LIBRARIES):
        assert out["gl"] == "osmesa" and out["pyopengl"] == "osmesa"
        assert out.get("error") is None
        assert out["shape"][:2] == [48, 48] and out["colours"] > 10  # a scene, not a blank
    else:
        assert out["gl"] is None
        assert "libosmesa6" in out["error"] and "\n" not in out["error"]


@pytest.mark.skipif(sys.platform != "linux", reason="glibc only")
def test_configure_tunes_the_allocator_once():
    out = run_py("""
        import json
        from oprl_cli import runtime
        a = runtime.configure().allocator_tuned
        b = runtime.configure(tune_malloc=False).allocator_tuned
        print(json.dumps([a, b, runtime.tune_allocator()]))
    """)
    assert out == [True, False, True]
