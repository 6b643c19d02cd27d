"""Rendering snippet pairs for people: one GIF per pair (A | B in step) and a static summary.

Which renderer a dataset gets (:func:`renderer_kind`):

* ``maze``: maze2d / PointMaze, drawn top-down with Pillow (:mod:`oprl_cli.render.maze`);
* ``cartpole``: open-ended CartPole, drawn with Pillow (:mod:`oprl_cli.render.cartpole`);
* ``mujoco``: HalfCheetah, Hopper, ... rendered offscreen by replaying qpos/qvel
  (:mod:`oprl_cli.render.mujoco`);
* ``plot``: anything else: line plots of the first observation dimensions with a moving cursor.

A renderer has ``size`` (panel width, height), ``frames(start, length) -> [PIL.Image]`` (one per
step) and ``summary(start_a, start_b, length) -> PIL.Image`` (both snippets overlaid).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

from PIL import Image, ImageDraw

from oprl_cli.envs.families import family_of
from oprl_cli.errors import OprlError
from oprl_cli.render.cartpole import CartPoleRenderer
from oprl_cli.render.compose import (COLOR_A, COLOR_B, Series, gif_bytes, legend_ab, line_plot,
                                     png_bytes, side_by_side, vstack, with_title)
from oprl_cli.render.maze import MazeRenderer
from oprl_cli.render.mujoco import MujocoRenderer  # imports MuJoCo itself only when it renders
RENDERERS = ("maze", "cartpole", "mujoco", "plot")


def renderer_kind(ds) -> str:
    """The renderer of the dataset's environment family (``meta["family"]``, recorded by
    `oprl collect`; guessed from its names for datasets without one)."""
    return family_of(ds.meta, ds.infos).renderer


class PlotRenderer:
    """Fallback for tasks without a drawing: the first observation dimensions over time."""

    name = "plot"

    def __init__(self, ds, size: int = 200, dims: int = 4):
        self.ds = ds
        self.dims = min(dims, ds.obs_dim)
        self.size = (int(size), int(size))

    def _plots(self, series_for, cursor=None, size=None):
        w, h = size or self.size
        ph = max(40, h // self.dims)
        ims = []
        for j in range(self.dims):
            ims.append(line_plot((w, ph), series_for(j), title=f"obs[{j}]", cursor=cursor))
        return vstack(ims, gap=0).resize((w, h)) if size is None else vstack(ims, gap=0)

    def frames(self, start: int, length: int) -> list[Image.Image]:
        obs = self.ds.observations[int(start):int(start) + int(length)]
        out = []
        for t in range(obs.shape[0]):
            out.append(self._plots(lambda j: [Series(obs[: t + 1, j], (90, 30, 140))], cursor=t))
        return out

    def summary(self, start_a: int, start_b: int, length: int, **_) -> Image.Image:
        a = self.ds.observations[int(start_a):int(start_a) + int(length)]
        b = self.ds.observations[int(start_b):int(start_b) + int(length)]
        img = self._plots(lambda j: [Series(a[:, j], COLOR_A), Series(b[:, j], COLOR_B)],
                          size=(max(320, 2 * self.size[0]), 90 * self.dims))
        out = with_title(img, "both snippets")
        legend_ab(ImageDraw.Draw(out), (out.width - 92, 5))
        return out


class PairFutures:
    """Renders pairs on one background thread, ahead of time, and keeps the last ``keep``
    results (futures, keyed by the pair's rows). One thread does all rendering: MuJoCo's GL
    context belongs to the thread that made it. A subclass says what ``_render(key)`` makes;
    with ``retry_failed`` a render that raised is tried again when next asked for."""

    def __init__(self, keep: int, thread_name: str, retry_failed: bool = False):
        self.keep = int(keep)
        self.retry_failed = retry_failed
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=thread_name)
        self._lock = threading.Lock()
        self._cache: OrderedDict = OrderedDict()

    def _render(self, key):
        raise NotImplementedError

    def future(self, pair) -> Future:
        key = (int(pair.start_a), int(pair.start_b), int(pair.length))
        with self._lock:
            f = self._cache.get(key)
            if f is None or (self.retry_failed and f.done() and f.exception() is not None):
                f = self._pool.submit(self._render, key)
                self._cache[key] = f
                while len(self._cache) > self.keep:
                    self._cache.popitem(last=False)
            else:
                self._cache.move_to_end(key)
            return f

    def prefetch(self, pairs) -> None:
        for p in pairs:
            self.future(p)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


_CACHE: dict[tuple[int, str, int], object] = {}
_CACHE_LOCK = threading.Lock()


def renderer_for(ds, size: int = 200, kind: str | None = None):
    """The renderer for ``ds`` (cached per dataset object, kind and size)."""
    kind = kind or renderer_kind(ds)
    key = (id(ds), kind, int(size))
    with _CACHE_LOCK:
        r = _CACHE.get(key)
        if r is not None and r.ds is ds:
            return r
    if kind == "maze":
        cls = MazeRenderer
    elif kind == "cartpole":
        cls = CartPoleRenderer
    elif kind == "mujoco":
        cls = MujocoRenderer
    elif kind == "plot":
        cls = PlotRenderer
    else:
        raise OprlError(f"unknown renderer '{kind}'; use one of {', '.join(RENDERERS)}")
    r = cls(ds, size)
    with _CACHE_LOCK:
        _CACHE[key] = r
    return r


@dataclass
class PairRender:
    frames: list  # side-by-side PIL images, one per step
    summary: Image.Image
    fps: float = 10.0
    colors: int = 96
    _gif: bytes | None = None
    extra: dict = field(default_factory=dict)  # e.g. pre-encoded terminal payloads

    @property
    def gif(self) -> bytes:
        """The animation as GIF bytes (encoded on first use)."""
        if self._gif is None:
            self._gif = gif_bytes(self.frames, self.fps, colors=self.colors)
        return self._gif

    def png(self) -> bytes:
        return png_bytes(self.summary)


def pair_frames(renderer, start_a: int, start_b: int, length: int) -> list[Image.Image]:
    return side_by_side(renderer.frames(start_a, length), renderer.frames(start_b, length))


def render_pair(ds, start_a: int, start_b: int, length: int, size: int = 200, fps: float = 10.0,
                summary: bool = True, renderer=None) -> PairRender:
    """Frames, GIF bytes and static summary of one pair."""
    r = renderer or renderer_for(ds, size)
    fa, fb = r.frames(start_a, length), r.frames(start_b, length)
    frames = side_by_side(fa, fb)
    summ = r.summary(start_a, start_b, length, frames_a=fa, frames_b=fb) if summary else frames[-1]
    return PairRender(frames, summ, fps, 64 if r.name == "mujoco" else 96)


def snippet_rows_ok(ds, start: int, length: int) -> bool:
    return 0 <= int(start) and int(start) + int(length) <= len(ds)


__all__ = ["renderer_for", "renderer_kind", "render_pair", "pair_frames", "PairRender",
           "PlotRenderer", "RENDERERS", "COLOR_A", "COLOR_B"]
