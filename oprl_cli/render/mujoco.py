"""MuJoCo snippets (HalfCheetah, Hopper, ...) rendered offscreen by replaying stored qpos/qvel.

The model comes from the environment in the dataset's ``meta["env_spec"]`` (or, failing that,
from its name: halfcheetah -> HalfCheetah-v5, hopper -> Hopper-v5, walker -> Walker2d-v5).
Each frame sets ``data.qpos``/``data.qvel`` from ``infos["qpos"]``/``infos["qvel"]``, runs
``mj_forward`` and renders; nothing is simulated. Datasets without qpos in their infos (D4RL
files) are replayed from the observation, which for these robots is ``qpos[1:]`` then ``qvel``;
the missing root x is then integrated from the x velocity, relative to the snippet's start.

Offscreen OpenGL: ``MUJOCO_GL=egl`` by default (``osmesa`` when no EGL library loads), chosen by
:func:`oprl_cli.runtime.configure` before the first GL context is made. Shadows and multisampling are switched off, which makes frames
3-10x faster. A tracking camera follows the torso from the side; the root x position is printed
in the corner so forward progress reads despite the moving camera.
"""

from __future__ import annotations

import threading
import warnings

import numpy as np
from PIL import Image, ImageDraw

from oprl_cli import runtime
from oprl_cli.errors import OprlError
from oprl_cli.render.compose import (COLOR_A, COLOR_B, Series, font, hstack, legend_ab,
                                     line_plot, vstack, with_title)

GUESS_ENV = (("halfcheetah", "HalfCheetah-v5"), ("cheetah", "HalfCheetah-v5"),
             ("hopper", "Hopper-v5"), ("walker", "Walker2d-v5"), ("ant", "Ant-v5"),
             ("swimmer", "Swimmer-v5"))
CAMERA = {  # per robot: distance, elevation, body to track
    "HalfCheetah": dict(distance=4.0, elevation=-15.0, body=1),
    "Hopper": dict(distance=3.2, elevation=-15.0, body=1),
    "Walker2d": dict(distance=3.6, elevation=-15.0, body=1),
}


def default_gl() -> str | None:
    """The offscreen GL platform (``MUJOCO_GL``) chosen by :func:`oprl_cli.runtime.configure`:
    the user's, else EGL, else OSMesa, else None."""
    return runtime.ensure().mujoco_gl


def env_spec_for(meta: dict) -> dict:
    spec = meta.get("env_spec") or meta.get("eval_env_spec")
    if spec and spec.get("id"):
        return spec
    name = f"{meta.get('task', '')} {meta.get('name', '')} {meta.get('minari_id', '')}".lower()
    for key, env_id in GUESS_ENV:
        if key in name:
            return {"id": env_id, "kwargs": {}}
    raise OprlError("the dataset names no MuJoCo environment (meta env_spec is empty and its name "
                    "is not one of halfcheetah, hopper, walker, ant); re-collect it with "
                    "`oprl collect`")


def make_model_env(spec: dict):
    """A gymnasium env built from an env_spec dict (only its model and dt are used)."""
    try:
        from oprl_cli.envs.make import make_env  # registers oprl's own envs too; lazy: the
        # fallback below covers an install where it cannot be imported
    except ImportError:
        make_env = None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if make_env is not None:
            return make_env(spec)
        import gymnasium as gym  # lazy: only this fallback needs it (slow to import)

        kwargs = dict(spec.get("kwargs") or {})
        kwargs.pop("render_mode", None)
        try:
            return gym.make(spec["id"], **kwargs)
        except Exception as e:  # noqa: BLE001 - any failure to build the env is reported alike
            raise OprlError(f"cannot build the dataset's environment '{spec.get('id')}' to "
                            f"render it ({type(e).__name__}: {e})") from e


class MujocoRenderer:
    name = "mujoco"

    def __init__(self, ds, size: int = 200):
        default_gl()  # MUJOCO_GL must be chosen before MuJoCo makes its first GL context
        import mujoco  # lazy: MuJoCo loads (and picks its GL) only when a MuJoCo pair renders

        self.mujoco = mujoco
        self.ds = ds
        spec = env_spec_for(ds.meta)
        self.env = make_model_env(spec)
        un = self.env.unwrapped
        if not hasattr(un, "model"):
            raise OprlError(f"environment '{spec.get('id')}' is not a MuJoCo environment")
        self.model = un.model
        self.dt = float(getattr(un, "dt", self.model.opt.timestep))
        self.model.light_castshadow[:] = 0
        self.model.vis.quality.offsamples = 0
        self.model.mat_reflectance[:] = 0  # no floor mirror: cleaner, faster, smaller GIFs
        big = self.model.mat_texrepeat[:, 0] > 8
        self.model.mat_texrepeat[big] *= 0.5  # coarser floor checks, still a motion cue
        w = int(size)
        self.size = (w, w)
        self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, w)
        self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, w)
        robot = spec["id"].split("-")[0]
        self.cam_cfg = CAMERA.get(robot, dict(distance=4.0, elevation=-15.0, body=1))
        self.qpos, self.qvel, self.relative_x = self._states()
        self._local = threading.local()

    def _states(self):
        nq, nv = self.model.nq, self.model.nv
        infos = self.ds.infos
        if "qpos" in infos and "qvel" in infos:
            qp, qv = infos["qpos"], infos["qvel"]
            if qp.shape[1] != nq or qv.shape[1] != nv:
                raise OprlError(f"{self.ds.source or 'dataset'}: infos qpos/qvel have sizes "
                                f"{qp.shape[1]}/{qv.shape[1]} but the environment's model has "
                                f"{nq}/{nv}; the dataset is for another environment")
            return qp, qv, False
        obs = self.ds.observations
        if obs.shape[1] == nq - 1 + nv:
            return None, None, True
        raise OprlError(f"{self.ds.source or 'dataset'}: no qpos/qvel in infos and the "
                        f"observation ({obs.shape[1]}) is not qpos[1:] + qvel ({nq - 1 + nv}); "
                        "re-collect the dataset with `oprl collect` to store them")

    def _snippet_states(self, start: int, length: int):
        rows = slice(int(start), int(start) + int(length))
        if not self.relative_x:
            return self.qpos[rows], self.qvel[rows]
        nq = self.model.nq
        obs = self.ds.observations[rows].astype(np.float64)
        qv = obs[:, nq - 1:]
        x = np.concatenate([[0.0], np.cumsum(qv[:-1, 0] * self.dt)])
        qp = np.concatenate([x[:, None], obs[:, :nq - 1]], axis=1)
        return qp, qv

    def _renderer(self):
        r = getattr(self._local, "renderer", None)
        if r is None:
            mj = self.mujoco
            try:
                r = mj.Renderer(self.model, self.size[1], self.size[0])
            except Exception as e:  # noqa: BLE001 - GL failures come in many types
                gl = runtime.ensure()
                raise OprlError(f"cannot render MuJoCo offscreen with MUJOCO_GL="
                                f"{gl.mujoco_gl or '(unset)'} ({gl.mujoco_gl_reason}; "
                                f"{type(e).__name__}: {e}); set MUJOCO_GL=egl (or "
                                "MUJOCO_GL=osmesa with libosmesa6 installed) before starting "
                                "oprl") from e
            cam = mj.MjvCamera()
            mj.mjv_defaultFreeCamera(self.model, cam)
            cam.type = mj.mjtCamera.mjCAMERA_TRACKING
            cam.trackbodyid = int(self.cam_cfg["body"])
            cam.distance = float(self.cam_cfg["distance"])
            cam.elevation = float(self.cam_cfg["elevation"])
            cam.azimuth = 90.0
            self._local.renderer = r
            self._local.cam = cam
            self._local.data = mj.MjData(self.model)
        return r, self._local.cam, self._local.data

    def frames(self, start: int, length: int) -> list[Image.Image]:
        mj = self.mujoco
        r, cam, data = self._renderer()
        qp, qv = self._snippet_states(start, length)
        out = []
        f = font(11)
        for t in range(qp.shape[0]):
            data.qpos[:] = qp[t]
            data.qvel[:] = qv[t]
            mj.mj_forward(self.model, data)
            r.update_scene(data, camera=cam)
            im = Image.fromarray(r.render())
            d = ImageDraw.Draw(im)
            lab = f"x {qp[t, 0]:+.2f} m" + (" (rel.)" if self.relative_x else "")
            d.text((5, im.height - 4), lab, fill=(255, 255, 255), font=f, anchor="ld",
                   stroke_width=2, stroke_fill=(0, 0, 0))
            out.append(im)
        return out

    def summary(self, start_a: int, start_b: int, length: int, frames_a=None,
                frames_b=None) -> Image.Image:
        k = 5
        rows = []
        for s, fr in ((start_a, frames_a), (start_b, frames_b)):
            fr = fr if fr is not None else self.frames(s, length)
            idx = np.linspace(0, len(fr) - 1, min(k, len(fr))).round().astype(int)
            thumbs = [fr[i].resize((self.size[0] // 2, self.size[1] // 2)) for i in idx]
            rows.append(hstack(thumbs, gap=2))
        strips = []
        for img, letter, col in ((rows[0], "A", COLOR_A), (rows[1], "B", COLOR_B)):
            lab = Image.new("RGB", (22, img.height), col)
            ImageDraw.Draw(lab).text((11, img.height // 2), letter, fill=(255, 255, 255),
                                     font=font(14), anchor="mm")
            strips.append(hstack([lab, img], gap=0))
        qa = self._snippet_states(start_a, length)[0]
        qb = self._snippet_states(start_b, length)[0]
        w = strips[0].width
        plot_x = line_plot((w, 110), [Series(qa[:, 0] - qa[0, 0], COLOR_A),
                                      Series(qb[:, 0] - qb[0, 0], COLOR_B)],
                           title="forward progress: root x minus its start (m)", marks=True)
        plot_z = line_plot((w, 110), [Series(qa[:, 1], COLOR_A), Series(qb[:, 1], COLOR_B)],
                           title="root height z (m)" if self.model.nq > 1 else "", marks=True)
        out = with_title(vstack([*strips, plot_x, plot_z]), "both snippets, start to end")
        legend_ab(ImageDraw.Draw(out), (out.width - 92, 5))
        return out
