"""Maze2D / PointMaze snippets drawn top-down with Pillow (no MuJoCo, ~1 ms a frame).

What a frame shows: walls and free cells from the dataset's ``meta["maze_map"]`` (strings,
``#`` wall, anything else free; known D4RL layouts are used when the map is missing), the
fixed evaluation goal ``meta["goal"]`` (green ring), the controller's current target from
``infos`` when stored (red cross), the path so far as a trail that darkens with time, the
snippet's start (hollow circle) and the current position (filled circle). The summary draws
both snippets' paths with their direction and speed (:func:`~oprl_cli.render.compose.draw_path`:
shaded pale to dark, each way of a back-and-forth on its own side, arrows evenly spaced in
time).

Coordinates follow Gymnasium-Robotics: cell (row, col) has its centre at
``x = (col + 0.5) * s - W*s/2``, ``y = H*s/2 - (row + 0.5) * s`` for a map W wide, H high and
``maze_size_scaling`` s (default 1).
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from oprl_cli.envs.tasks import maze_map_for, normalize_map  # noqa: F401 - the envs' layouts
from oprl_cli.errors import OprlError
from oprl_cli.render.compose import COLOR_A, COLOR_B, draw_path, font, legend_ab, with_title

WALL = (59, 59, 79)
FREE = (244, 241, 234)
GRID = (226, 222, 212)
GOAL = (40, 160, 70)
TARGET = (210, 40, 40)
TRAIL0 = np.array([200, 180, 230], np.float64)  # trail colour at the snippet's start
TRAIL1 = np.array([90, 30, 140], np.float64)  # ... and at its end
POS = (20, 20, 20)

ARROWS = 8  # arrowheads per snippet in the summary, evenly spaced in time
CROP = 0.7  # cells of the outer wall ring not shown
TARGET_KEYS = ("target", "current_target", "desired_goal", "goal", "waypoint_target")


def target_info(infos: dict) -> np.ndarray | None:
    for k in TARGET_KEYS:
        v = infos.get(k)
        if v is not None and v.ndim == 2 and v.shape[1] >= 2:
            return v
    return None


class MazeRenderer:
    """Top-down frames of maze snippets; one background drawn once and reused."""

    name = "maze"

    def __init__(self, ds, size: int = 200):
        mp = maze_map_for(ds.meta)
        if mp is None:
            raise OprlError(f"{ds.source or 'dataset'}: no maze_map in its metadata and no known "
                            "maze in its name; re-collect it with `oprl collect`")
        self.ds = ds
        self.map = mp
        self.H, self.W = len(mp), len(mp[0])
        self.scaling = float(ds.meta.get("maze_size_scaling", 1.0) or 1.0)
        # the outer ring is always wall: show only a strip of it
        self.crop = CROP if all(set(r[0] + r[-1]) == {"#"} for r in mp) and \
            set(mp[0]) == {"#"} and set(mp[-1]) == {"#"} else 0.0
        self.cell = max(4.0, float(size) / (self.W - 2 * self.crop))
        self.size = self._size(self.cell)
        self.pos = ds.observations[:, :2]
        self.target = target_info(ds.infos)
        g = ds.meta.get("goal")
        self.goal = None if g is None else np.asarray(g, np.float64).reshape(-1)[:2]
        if self.goal is None:
            for r, row in enumerate(mp):
                c = row.find("G")
                if c >= 0:
                    self.goal = self.cell_center(r, c)
        self.background = self._background()

    # world (x, y) -> pixel (u, v)
    def cell_center(self, r: int, c: int) -> np.ndarray:
        s = self.scaling
        return np.array([(c + 0.5) * s - self.W * s / 2, self.H * s / 2 - (r + 0.5) * s])

    def _size(self, c: float) -> tuple[int, int]:
        return (int(round(c * (self.W - 2 * self.crop))), int(round(c * (self.H - 2 * self.crop))))

    def to_px(self, xy: np.ndarray, cell: float | None = None) -> np.ndarray:
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        s = self.scaling
        c = self.cell if cell is None else cell
        u = (xy[:, 0] / s + self.W / 2 - self.crop) * c
        v = (self.H / 2 - xy[:, 1] / s - self.crop) * c
        return np.stack([u, v], axis=1)

    def _background(self, cell: float | None = None) -> Image.Image:
        c = self.cell if cell is None else cell
        im = Image.new("RGB", self._size(c), FREE)
        d = ImageDraw.Draw(im)
        o = self.crop * c
        for r, row in enumerate(self.map):
            for k, ch in enumerate(row):
                box = (k * c - o, r * c - o, (k + 1) * c - 1 - o, (r + 1) * c - 1 - o)
                if ch == "#":
                    d.rectangle(box, fill=WALL)
                else:
                    d.rectangle(box, fill=FREE, outline=GRID)
        if self.goal is not None:
            u, v = self.to_px(self.goal, c)[0]
            rad = max(4.0, 0.28 * c)
            d.ellipse((u - rad, v - rad, u + rad, v + rad), outline=GOAL,
                      width=max(2, int(c / 16)))
            d.ellipse((u - 2, v - 2, u + 2, v + 2), fill=GOAL)
        return im

    def _marker_radius(self, cell: float | None = None) -> float:
        return max(3.0, 0.09 * (self.cell if cell is None else cell))

    def frames(self, start: int, length: int) -> list[Image.Image]:
        rows = slice(int(start), int(start) + int(length))
        px = self.to_px(self.pos[rows])
        tg = None if self.target is None else self.to_px(self.target[rows, :2])
        n = px.shape[0]
        trail = self.background.copy()
        dt = ImageDraw.Draw(trail)
        rad = self._marker_radius()
        lw = max(2, int(self.cell / 20))
        out = []
        for t in range(n):
            if t:
                col = TRAIL0 + (TRAIL1 - TRAIL0) * (t / max(1, n - 1))
                dt.line((*px[t - 1], *px[t]), fill=tuple(int(v) for v in col), width=lw)
            im = trail.copy()
            d = ImageDraw.Draw(im)
            u0, v0 = px[0]
            d.ellipse((u0 - rad, v0 - rad, u0 + rad, v0 + rad), outline=POS, width=2)
            if tg is not None:
                tu, tv = tg[t]
                k = rad + 1
                d.line((tu - k, tv - k, tu + k, tv + k), fill=TARGET, width=2)
                d.line((tu - k, tv + k, tu + k, tv - k), fill=TARGET, width=2)
            u, v = px[t]
            d.ellipse((u - rad, v - rad, u + rad, v + rad), fill=POS)
            out.append(im)
        return out

    def summary(self, start_a: int, start_b: int, length: int, **_) -> Image.Image:
        c = max(self.cell, 320.0 / (self.W - 2 * self.crop))
        im = self._background(c)
        d = ImageDraw.Draw(im)
        rad = self._marker_radius(c)
        lw = max(3, int(c / 18))
        for s, col in ((start_a, COLOR_A), (start_b, COLOR_B)):
            px = self.to_px(self.pos[int(s):int(s) + int(length)], c)
            draw_path(d, px, col, width=lw, arrows=ARROWS, radius=rad)
        for s, letter, col in ((start_a, "A", COLOR_A), (start_b, "B", COLOR_B)):
            u, v = self.to_px(self.pos[int(s) + int(length) - 1], c)[0]
            d.text((u + rad + 2, v - rad - 2), letter, fill=col, font=font(15), anchor="ld",
                   stroke_width=2, stroke_fill=(255, 255, 255))
        out = with_title(with_title(im, "pale \u2192 dark: early \u2192 late; arrows evenly "
                                    "spaced in time", height=16),
                         "both snippets: \u25cb start, \u25cf end")
        legend_ab(ImageDraw.Draw(out), (out.width - 92, 5))
        return out


__all__ = ["MazeRenderer", "maze_map_for", "normalize_map"]
