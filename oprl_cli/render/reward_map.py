"""Reward maps: a reward over a maze's (x, y) plane as a heatmap, walls and rollouts drawn.

Pure functions on arrays (no torch, no gymnasium): :func:`map_grid` lays a grid of square bins
over the maze (``per_cell`` bins a side in every cell), :func:`map_states` makes the states at
which a reward is evaluated, :func:`bin_means` averages the rewards of those states per bin and
:func:`draw_map` draws one or two panels side by side (learned | true) with a colour bar (the
panel's min and max) under each and the rollouts drawn on both.

**Velocity convention.** A PointMaze observation is ``(x, y, vx, vy)``; a map shows (x, y)
only. With ``velocity="data"`` (the default of ``oprl reward-map``) the value of a bin is the
mean reward over up to ``samples`` dataset states whose position lies in that bin (a seeded
subsample), each with its position moved to the bin's centre and its recorded velocity (and
any further observation entries) kept: the reward the data's own motion there earns. This is
the convention that makes velocity-dependent rewards (orbits, shapes) visible: a bin on the
anticlockwise side of an orbit shows the reward of the velocities the data has there. A bin no
dataset state falls into gets one state with velocity 0 (:attr:`MapStates.empty` counts them).
With ``velocity="zero"`` every bin is one state at its centre with velocity 0. The same states
go to the learned reward model and to the true task reward, so the two panels are comparable.

Each panel is coloured from its own minimum (dark purple) to its own maximum (yellow)
(:func:`colormap`, viridis): a learned reward is only defined up to scale and offset, so the
panels compare shapes, not numbers. The numbers are printed under each colour bar.

Coordinates follow Gymnasium-Robotics (:mod:`oprl_cli.envs.tasks`): cell (row, col) has its
centre at ``x = (col + 0.5) s - W s / 2``, ``y = H s / 2 - (row + 0.5) s`` (``s`` the
``maze_size_scaling``). Grid bin (i, j) of a ``per_cell``-bin grid spans ``x`` from
``j s / per_cell - W s / 2`` and ``y`` down from ``H s / 2 - i s / per_cell``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from PIL import Image, ImageDraw

from oprl_cli.errors import OprlError
from oprl_cli.render.compose import font

VELOCITY_MODES = ("data", "zero")
WALL = (59, 59, 79)
NODATA = (200, 200, 200)
GOAL = (255, 255, 255)
BG = (255, 255, 255)
TEXT = (40, 40, 40)
TITLE_H = 24
CBAR_H = 36  # colour bar (12 px) + min / max labels under each panel
GAP = 12
LEGEND_ROW_H = 20
#: rollout colours (cycled), each drawn over a black under-stroke so it shows on any colour
PATH_COLORS = ((230, 30, 40), (255, 255, 255), (255, 140, 0), (255, 110, 200), (0, 200, 255),
               (150, 255, 120))

# viridis, 9 anchors (matplotlib's values at 0, 1/8, ..., 1), linearly interpolated
_VIRIDIS = np.array([[68, 1, 84], [71, 44, 122], [59, 81, 139], [44, 113, 142], [33, 144, 141],
                     [39, 173, 129], [92, 200, 99], [170, 220, 50], [253, 231, 37]], np.float64)


def colormap(t) -> np.ndarray:
    """Viridis colours (uint8 RGB, shape ``t.shape + (3,)``) of values ``t`` in [0, 1]
    (clipped): 0 dark purple, 1 yellow; brightness rises monotonically with ``t``."""
    t = np.clip(np.asarray(t, np.float64), 0.0, 1.0)
    k = len(_VIRIDIS) - 1
    f = t * k
    i = np.minimum(f.astype(np.int64), k - 1)
    w = (f - i)[..., None]
    return np.round(_VIRIDIS[i] * (1 - w) + _VIRIDIS[i + 1] * w).astype(np.uint8)


# ---- the grid ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class MapGrid:
    """Square bins over a maze: ``per_cell`` a side in each cell of ``layout``."""

    layout: tuple[str, ...]  # '#' wall, anything else free
    per_cell: int
    scaling: float = 1.0

    @property
    def height(self) -> int:  # cells
        return len(self.layout)

    @property
    def width(self) -> int:
        return len(self.layout[0])

    @property
    def shape(self) -> tuple[int, int]:  # bins (rows, cols)
        return (self.height * self.per_cell, self.width * self.per_cell)

    @property
    def bin_size(self) -> float:
        return self.scaling / self.per_cell

    def free(self) -> np.ndarray:
        """(rows, cols) bool: the bin lies in a free cell."""
        cells = np.array([[ch != "#" for ch in row] for row in self.layout])
        return np.repeat(np.repeat(cells, self.per_cell, axis=0), self.per_cell, axis=1)

    def centres(self) -> np.ndarray:
        """(rows, cols, 2) (x, y) of every bin's centre."""
        R, C = self.shape
        b = self.bin_size
        x = (np.arange(C) + 0.5) * b - self.width * self.scaling / 2
        y = self.height * self.scaling / 2 - (np.arange(R) + 0.5) * b
        return np.stack(np.meshgrid(x, y), axis=-1)

    def bin_of(self, xy) -> tuple[np.ndarray, np.ndarray]:
        """Bin (row, col) of each point; -1 for a point outside the maze."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        b = self.bin_size
        col = np.floor((xy[:, 0] + self.width * self.scaling / 2) / b).astype(np.int64)
        row = np.floor((self.height * self.scaling / 2 - xy[:, 1]) / b).astype(np.int64)
        R, C = self.shape
        out = (row < 0) | (row >= R) | (col < 0) | (col >= C)
        row[out] = -1
        col[out] = -1
        return row, col


def map_grid(layout: Sequence[str], per_cell: int = 8, scaling: float = 1.0) -> MapGrid:
    if per_cell < 1 or per_cell > 64:
        raise OprlError(f"--bins-per-cell must be between 1 and 64, got {per_cell}")
    rows = tuple(str(r) for r in layout)
    if not rows or len({len(r) for r in rows}) != 1:
        raise OprlError("the maze layout is not a rectangle of cells; re-collect the dataset "
                        "with `oprl collect`")
    return MapGrid(rows, int(per_cell), float(scaling))


# ---- the states a map evaluates -----------------------------------------------------------------

@dataclass
class MapStates:
    """States to score and the free bin each belongs to (flat index ``row * cols + col``)."""

    observations: np.ndarray  # (N, obs_dim) float32
    actions: np.ndarray | None  # (N, act_dim) the data's actions (zeros in velocity 0 rows)
    bins: np.ndarray  # (N,) int64
    empty: int  # free bins no dataset state fell into (scored at velocity 0)
    free_bins: int


def map_states(grid: MapGrid, observations, actions=None, velocity: str = "data",
               samples: int = 16, seed: int = 0) -> MapStates:
    """The states each free bin of ``grid`` is scored at (see the module's velocity
    convention). ``observations`` are the dataset's ``(T, d)``, ``d >= 2`` (x, y first)."""
    if velocity not in VELOCITY_MODES:
        raise OprlError(f"--velocity must be one of {', '.join(VELOCITY_MODES)}, got "
                        f"'{velocity}'")
    if samples < 1:
        raise OprlError(f"--samples must be positive, got {samples}")
    obs = np.asarray(observations, np.float32)
    if obs.ndim != 2 or obs.shape[1] < 2:
        raise OprlError(f"a reward map needs (x, y) observations; the dataset's are "
                        f"{list(obs.shape[1:])}")
    d = obs.shape[1]
    acts = None if actions is None else np.asarray(actions, np.float32)
    R, C = grid.shape
    free = grid.free().ravel()
    centres = grid.centres().reshape(-1, 2)
    free_idx = np.flatnonzero(free)
    picked_rows = np.zeros(0, np.int64)
    picked_bins = np.zeros(0, np.int64)
    if velocity == "data" and len(obs):
        r, c = grid.bin_of(obs[:, :2])
        flat = np.where(r >= 0, r * C + c, -1)
        ok = flat >= 0
        ok[ok] = free[flat[ok]]
        rows = np.flatnonzero(ok)
        rng = np.random.default_rng(seed)
        rows = rows[rng.permutation(len(rows))]
        b = flat[rows]
        order = np.argsort(b, kind="stable")
        rows, b = rows[order], b[order]
        if len(b):
            first = np.r_[0, np.flatnonzero(np.diff(b)) + 1]
            start = np.repeat(first, np.diff(np.r_[first, len(b)]))
            keep = (np.arange(len(b)) - start) < samples
            picked_rows, picked_bins = rows[keep], b[keep]
    have = np.zeros(R * C, bool)
    have[picked_bins] = True
    missing = free_idx[~have[free_idx]]
    n_data, n_zero = len(picked_rows), len(missing)
    o = np.zeros((n_data + n_zero, d), np.float32)
    o[:n_data] = obs[picked_rows]
    o[:n_data, :2] = centres[picked_bins]
    o[n_data:, :2] = centres[missing]
    a = None
    if acts is not None:
        a = np.zeros((n_data + n_zero,) + acts.shape[1:], np.float32)
        a[:n_data] = acts[picked_rows]
    return MapStates(o, a, np.r_[picked_bins, missing].astype(np.int64),
                     int(n_zero) if velocity == "data" else 0, int(len(free_idx)))


def bin_means(grid: MapGrid, values, bins) -> np.ndarray:
    """(rows, cols) float64: the mean of ``values`` per bin; NaN where no value (walls)."""
    R, C = grid.shape
    v = np.asarray(values, np.float64).ravel()
    b = np.asarray(bins, np.int64).ravel()
    if v.shape != b.shape:
        raise ValueError(f"{v.shape[0]} values for {b.shape[0]} bins")
    s = np.bincount(b, weights=v, minlength=R * C)
    n = np.bincount(b, minlength=R * C)
    out = np.full(R * C, np.nan)
    out[n > 0] = s[n > 0] / n[n > 0]
    return out.reshape(R, C)


# ---- drawing ---------------------------------------------------------------------------------

@dataclass
class Panel:
    """One heatmap: ``values`` (rows, cols) on the grid, NaN where nothing is drawn."""

    title: str
    values: np.ndarray

    @property
    def range(self) -> tuple[float, float]:
        v = self.values[np.isfinite(self.values)]
        if not v.size:
            return (0.0, 0.0)
        return (float(v.min()), float(v.max()))


@dataclass
class Path_:
    """A rollout to draw: (T, 2) positions, its legend label."""

    xy: np.ndarray
    label: str
    color: tuple[int, int, int] = (230, 30, 40)


@dataclass
class MapLayout:
    """Pixel geometry of a reward-map image (see :func:`map_layout`)."""

    panels: int
    panel_w: int
    panel_h: int
    legend_rows: int
    cell: float  # pixels per maze cell

    @property
    def width(self) -> int:
        return self.panels * self.panel_w + (self.panels - 1) * GAP

    @property
    def height(self) -> int:
        return TITLE_H + self.panel_h + CBAR_H + self.legend_rows * LEGEND_ROW_H

    def panel_box(self, k: int) -> tuple[int, int, int, int]:
        """(left, top, right, bottom) of the heatmap of panel ``k`` (0-based)."""
        x0 = k * (self.panel_w + GAP)
        return (x0, TITLE_H, x0 + self.panel_w, TITLE_H + self.panel_h)


def map_layout(grid: MapGrid, panels: int, size: int = 320,
               legend: Sequence[str] = ()) -> MapLayout:
    """Each panel ``size`` pixels wide (cells square), a title bar above, a colour bar below,
    the rollouts' ``legend`` labels at the bottom (in the rows :func:`legend_slots` flows
    them into)."""
    if size < 64 or size > 4096:
        raise OprlError(f"--size must be between 64 and 4096 pixels, got {size}")
    cell = size / grid.width
    lay = MapLayout(int(panels), int(size), int(round(cell * grid.height)), 0, cell)
    slots = legend_slots(list(legend), lay.width, font(12))
    lay.legend_rows = max((r for _, r, _ in slots), default=-1) + 1
    return lay


#: legend geometry: a line sample, the gap to its text, the margin after the text
_SAMPLE_W, _TEXT_GAP, _ENTRY_PAD, _LEGEND_X0 = 22, 6, 14, 6


def _shorten(label: str, max_w: float, fnt) -> str:
    """``label``, or its start and end around '…' so that it is at most ``max_w`` wide."""
    if fnt.getlength(label) <= max_w:
        return label
    keep = len(label)
    while keep > 2:
        keep -= 1
        head = (keep + 1) // 2
        s = label[:head] + "…" + label[len(label) - (keep - head):]
        if fnt.getlength(s) <= max_w:
            return s
    return label[:1] + "…"


def legend_slots(labels: Sequence[str], width: int, fnt) -> list[tuple[float, int, str]]:
    """Where each legend entry goes: ``(x, row, text)``. Entries start on a grid of 3 columns
    and take as many columns as their measured text needs; an entry that does not fit in what
    is left of its row starts the next one, and text wider than the whole image is shortened
    in the middle (so no two entries overlap and none runs off the image)."""
    col_w = (width - _LEGEND_X0) / 3
    full = width - _LEGEND_X0 - _SAMPLE_W - _TEXT_GAP - 2
    out, row, col = [], 0, 0
    for lab in labels:
        text = _shorten(lab, full, fnt)
        need = _SAMPLE_W + _TEXT_GAP + fnt.getlength(text) + _ENTRY_PAD
        span = min(3, max(1, int(np.ceil(need / col_w))))
        if col + span > 3:
            row, col = row + 1, 0
        out.append((_LEGEND_X0 + col * col_w, row, text))
        col += span
    return out


def _fmt(v: float) -> str:
    return f"{v:.3g}" if abs(v) < 1e4 else f"{v:.2e}"


def heat_image(grid: MapGrid, values: np.ndarray, size: tuple[int, int],
               lo: float | None = None, hi: float | None = None) -> Image.Image:
    """The heatmap alone: each bin coloured by ``(value - lo) / (hi - lo)``, walls dark, bins
    without a value grey; scaled to ``size`` with square bin blocks (nearest neighbour)."""
    v = np.asarray(values, np.float64)
    fin = np.isfinite(v)
    if lo is None or hi is None:
        lo, hi = (float(v[fin].min()), float(v[fin].max())) if fin.any() else (0.0, 0.0)
    t = (v - lo) / (hi - lo) if hi > lo else np.full(v.shape, 0.5)
    rgb = colormap(np.where(fin, t, 0.0))
    rgb[~fin] = NODATA
    rgb[~grid.free()] = WALL
    return Image.fromarray(rgb, "RGB").resize(size, Image.NEAREST)


def draw_map(grid: MapGrid, panels: Sequence[Panel], paths: Sequence[Path_] = (),
             goal=None, size: int = 320) -> Image.Image:
    """The reward-map image: ``panels`` side by side (each coloured from its own min to max,
    min / max under its colour bar), the goal (white ring), each rollout drawn on
    every panel (○ start, ● end), a legend of the rollouts at the bottom."""
    if not panels:
        raise OprlError("nothing to draw: give a reward model (--model) or a task (--task)")
    labels = list(dict.fromkeys(p.label for p in paths))
    lay = map_layout(grid, len(panels), size, legend=labels)
    im = Image.new("RGB", (lay.width, lay.height), BG)
    d = ImageDraw.Draw(im)
    c = lay.cell
    lw = max(2, int(c / 14))
    rad = max(3.0, 0.08 * c)
    f_title, f_small = font(14), font(12)
    for k, p in enumerate(panels):
        x0, y0, x1, y1 = lay.panel_box(k)
        lo, hi = p.range
        im.paste(heat_image(grid, p.values, (lay.panel_w, lay.panel_h), lo, hi), (x0, y0))
        d.text((x0 + 4, TITLE_H // 2), p.title, fill=TEXT, font=f_title, anchor="lm")

        def px(xy):
            xy = np.asarray(xy, np.float64).reshape(-1, 2)
            u = x0 + (xy[:, 0] / grid.scaling + grid.width / 2) * c
            v = y0 + (grid.height / 2 - xy[:, 1] / grid.scaling) * c
            return np.stack([u, v], axis=1)

        if goal is not None:
            u, v = px(goal)[0]
            gr = max(5.0, 0.25 * c)
            d.ellipse((u - gr, v - gr, u + gr, v + gr), outline=(0, 0, 0), width=lw + 2)
            d.ellipse((u - gr, v - gr, u + gr, v + gr), outline=GOAL, width=lw)
        for path in paths:
            q = [tuple(t) for t in px(path.xy)]
            if len(q) > 1:
                d.line(q, fill=(0, 0, 0), width=lw + 2, joint="curve")
                d.line(q, fill=path.color, width=lw, joint="curve")
            if q:
                u, v = q[0]
                d.ellipse((u - rad, v - rad, u + rad, v + rad), fill=(0, 0, 0))
                d.ellipse((u - rad + 1.5, v - rad + 1.5, u + rad - 1.5, v + rad - 1.5),
                          fill=BG)
                u, v = q[-1]
                d.ellipse((u - rad - 1, v - rad - 1, u + rad + 1, v + rad + 1), fill=(0, 0, 0))
                d.ellipse((u - rad, v - rad, u + rad, v + rad), fill=path.color)
        # colour bar: min on the left, max on the right
        by = y1 + 4
        bar = colormap(np.linspace(0, 1, max(2, lay.panel_w - 8)))[None].repeat(12, axis=0)
        im.paste(Image.fromarray(bar, "RGB"), (x0 + 4, by))
        d.text((x0 + 4, by + 14), f"min {_fmt(lo)}", fill=TEXT, font=f_small, anchor="lt")
        d.text((x1 - 4, by + 14), f"max {_fmt(hi)}", fill=TEXT, font=f_small, anchor="rt")
    ly = TITLE_H + lay.panel_h + CBAR_H
    colors = {p.label: p.color for p in paths}
    for lab, (x, row, text) in zip(labels, legend_slots(labels, lay.width, f_small)):
        y = ly + row * LEGEND_ROW_H + LEGEND_ROW_H // 2
        d.line((x, y, x + _SAMPLE_W, y), fill=(0, 0, 0), width=lw + 2)
        d.line((x, y, x + _SAMPLE_W, y), fill=colors[lab], width=lw)
        d.text((x + _SAMPLE_W + _TEXT_GAP, y), text, fill=TEXT, font=f_small, anchor="lm")
    return im


@dataclass
class RewardMap:
    """What :func:`oprl_cli.api.reward_map` made: the image and the numbers behind it."""

    image: Image.Image
    grid: MapGrid
    panels: list[Panel]
    velocity: str
    states: int  # states scored per panel
    empty_bins: int
    rollouts: list[dict] = field(default_factory=list)


__all__ = ["MapGrid", "map_grid", "map_states", "MapStates", "bin_means", "colormap",
           "draw_map", "heat_image", "legend_slots", "map_layout", "MapLayout", "Panel", "Path_",
           "RewardMap", "VELOCITY_MODES", "PATH_COLORS"]
