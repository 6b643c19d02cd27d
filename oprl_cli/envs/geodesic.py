"""Geodesic (corridor) distance in a maze: the length of the shortest path from a point to a
goal that stays in the free cells. Pure numpy on arrays; no gymnasium import.

Walls are the layout's ``#`` cells, unit squares in Gymnasium-Robotics coordinates
(:func:`oprl_cli.envs.tasks.cell_xy`). The ball is treated as a point that may slide along a
wall but not pass between two walls that touch only at a corner (a diagonal "pinch": the 4-
connected cell graph has no edge there either, and the ball, of radius 0.1, cannot squeeze
through).

**Definition.** ``D(p)`` is the Euclidean length of the shortest free path from ``p`` to the
goal. Such a path is straight between its bends and bends only at convex wall corners (grid
points with exactly one wall among the four cells around them), so

    D(p) = min over u in {goal} + corners, u visible from p, of |p - u| + D(u),

with ``D(u)`` of the corners from a shortest-path search over their visibility graph. Where
the straight line to the goal is free, ``D(p) = |p - goal|``; ``D`` is continuous and
1-Lipschitz in the free space, and never less than the straight-line distance.

**Evaluation.** ``D`` is computed exactly on a grid of ``(GEO_PER_CELL + 1)^2`` points in every
free cell (each cell has its own grid, so that the two sides of a pinch keep their own values)
and interpolated bilinearly inside the cell; in the goal's own cell it is ``|p - goal|``
exactly. The table is built once per (layout, goal) (about 0.1 s) and cached; a query costs a
few array operations per point. Interpolation error: below 0.01 (tested against the exact
formula). Points off the free cells (inside a wall, outside the maze) are moved to the nearest
free cell first.
"""

from __future__ import annotations

import functools

import numpy as np

from oprl_cli.envs.tasks import WALL, cell_xy, free_cells, xy_cell, xy_cells

#: grid intervals per cell side of the interpolation table
GEO_PER_CELL = 20
_PINCH = 1e-3   # half-size of the blocker square closing a diagonal pinch
_NUDGE = 2e-3   # table points are moved this far into their cell (off the pinch blockers)
_EPS = 1e-12


def _walls(layout) -> tuple[np.ndarray, list[tuple[float, float]], list[tuple[float, float]]]:
    """Wall boxes ``(M, 4)`` as (x0, x1, y0, y1) (only those whose interior meets the free
    cells' bounding box, plus one tiny box per pinch), the pinch points and the convex wall
    corners (the bends of shortest paths)."""
    H, W = len(layout), len(layout[0])

    def wall(r, c):
        return not (0 <= r < H and 0 <= c < W) or layout[r][c] == WALL

    fc = free_cells(layout)
    x_lo = min(cell_xy(layout, r, c)[0] for r, c in fc) - 0.5
    x_hi = max(cell_xy(layout, r, c)[0] for r, c in fc) + 0.5
    y_lo = min(cell_xy(layout, r, c)[1] for r, c in fc) - 0.5
    y_hi = max(cell_xy(layout, r, c)[1] for r, c in fc) + 0.5
    boxes = []
    for r in range(H):
        for c in range(W):
            if wall(r, c):
                x, y = cell_xy(layout, r, c)
                b = (x - 0.5, x + 0.5, y - 0.5, y + 0.5)
                if b[0] < x_hi and b[1] > x_lo and b[2] < y_hi and b[3] > y_lo:
                    boxes.append(b)
    pinches, corners = [], []
    for r in range(-1, H):          # grid point below-right of cell (r, c)
        for c in range(-1, W):
            q = (r, c), (r, c + 1), (r + 1, c), (r + 1, c + 1)  # tl, tr, bl, br
            w = [wall(*k) for k in q]
            x, y = cell_xy(layout, r, c)
            pt = (x + 0.5, y - 0.5)
            if sum(w) == 1:
                corners.append(pt)
            elif w == [True, False, False, True] or w == [False, True, True, False]:
                pinches.append(pt)
    for x, y in pinches:
        boxes.append((x - _PINCH, x + _PINCH, y - _PINCH, y + _PINCH))
    return np.asarray(boxes, np.float64).reshape(-1, 4), pinches, corners


def _visible(p: np.ndarray, u: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """``(N, K)`` bool: the segment from each point ``p (N, 2)`` to each ``u (K, 2)`` meets no
    box's open interior (slab test; touching an edge or a corner is allowed)."""
    a = p[:, None, None, :]                       # (N, 1, 1, 2)
    d = (u[None, :, None, :] - a)                 # (N, K, 1, 2)
    lo = boxes[None, None, :, [0, 2]]             # (1, 1, M, 2)
    hi = boxes[None, None, :, [1, 3]]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - a) / d
        t2 = (hi - a) / d
    flat = np.abs(d) < _EPS
    inside = (a > lo + _EPS) & (a < hi - _EPS)   # for a coordinate that does not move
    t_in = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    t_out = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    enter = np.maximum(np.maximum(t_in[..., 0], t_in[..., 1]), 0.0)
    leave = np.minimum(np.minimum(t_out[..., 0], t_out[..., 1]), 1.0)
    return ~(leave - enter > 1e-9).any(axis=2)


@functools.lru_cache(maxsize=16)
def _table(layout: tuple[str, ...], goal: tuple[float, float], per_cell: int):
    boxes, _, corners = _walls(layout)
    g = np.asarray(goal, np.float64)
    nodes = np.asarray([g] + corners, np.float64).reshape(-1, 2)
    # shortest paths over the visibility graph of the goal and the corners (Floyd-Warshall)
    vis = _visible(nodes, nodes, boxes)
    dist = np.sqrt(((nodes[:, None] - nodes[None]) ** 2).sum(-1))
    w = np.where(vis, dist, np.inf)
    for k in range(len(nodes)):
        w = np.minimum(w, w[:, k:k + 1] + w[k:k + 1, :])
    d_node = w[:, 0]
    H, W = len(layout), len(layout[0])
    tab = np.full((H, W, per_cell + 1, per_cell + 1), np.nan)
    s = np.linspace(0.0, 1.0, per_cell + 1)
    for r, c in free_cells(layout):
        x, y = cell_xy(layout, r, c)
        # table index [i, j]: x = x0 + s_i, y = y0 + s_j (x0, y0 the cell's lower-left corner)
        px = np.clip(x - 0.5 + s, x - 0.5 + _NUDGE, x + 0.5 - _NUDGE)
        py = np.clip(y - 0.5 + s, y - 0.5 + _NUDGE, y + 0.5 - _NUDGE)
        pts = np.stack(np.meshgrid(px, py, indexing="ij"), -1).reshape(-1, 2)
        via = np.sqrt(((pts[:, None] - nodes[None]) ** 2).sum(-1)) + d_node[None]
        via = np.where(_visible(pts, nodes, boxes), via, np.inf)
        tab[r, c] = via.min(axis=1).reshape(per_cell + 1, per_cell + 1)
    # each layout cell's nearest free cell (itself when free), for points off the free cells
    fc = np.asarray(free_cells(layout))
    rr, cc = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    k = (((rr[..., None] - fc[:, 0]) ** 2 + (cc[..., None] - fc[:, 1]) ** 2)).argmin(-1)
    return tab, fc[k], nodes, d_node, boxes


def exact_distance(points, layout, goal) -> np.ndarray:
    """``D(p)`` by the exact formula (no table): ``(N,)``. For tests and small inputs (it tests
    every point against every corner and wall). Points must lie in free cells."""
    _, _, nodes, d_node, boxes = _table(tuple(layout), (float(goal[0]), float(goal[1])),
                                        GEO_PER_CELL)
    p = np.asarray(points, np.float64).reshape(-1, 2)
    via = np.sqrt(((p[:, None] - nodes[None]) ** 2).sum(-1)) + d_node[None]
    return np.where(_visible(p, nodes, boxes), via, np.inf).min(axis=1)


def geodesic_distance(points, layout, goal, per_cell: int = GEO_PER_CELL) -> np.ndarray:
    """Corridor distance ``(N,)`` from each point's (x, y) (the first two columns of ``points``)
    to ``goal`` in the maze ``layout`` (strings, ``#`` wall), vectorised (module doc)."""
    layout = tuple(layout)
    gx, gy = float(goal[0]), float(goal[1])
    tab, nearest, _, _, _ = _table(layout, (gx, gy), int(per_cell))
    p = np.asarray(points, np.float64).reshape(len(points), -1)[:, :2]
    H, W = len(layout), len(layout[0])
    x, y = p[:, 0], p[:, 1]
    rc = nearest[xy_cells(layout, x, y)]
    r, c = rc[:, 0], rc[:, 1]
    x0 = c - W / 2.0                   # the cell's lower-left corner
    y0 = H / 2.0 - (r + 1)
    u = np.clip(x - x0, 0.0, 1.0) * per_cell
    v = np.clip(y - y0, 0.0, 1.0) * per_cell
    i = np.minimum(u.astype(np.int64), per_cell - 1)
    j = np.minimum(v.astype(np.int64), per_cell - 1)
    fu, fv = u - i, v - j
    d = ((1 - fu) * (1 - fv) * tab[r, c, i, j] + fu * (1 - fv) * tab[r, c, i + 1, j]
         + (1 - fu) * fv * tab[r, c, i, j + 1] + fu * fv * tab[r, c, i + 1, j + 1])
    gr, gc = xy_cell(layout, gx, gy)
    in_goal = (r == gr) & (c == gc)
    straight = np.sqrt((x - gx) ** 2 + (y - gy) ** 2)
    return np.where(in_goal, straight, d)
