"""The maze's geodesic (corridor) distance and the medium-constrained task reward built on it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from oprl_cli.envs import behaviours as b
from oprl_cli.envs.geodesic import exact_distance, geodesic_distance
from oprl_cli.envs.task_rewards import get_task_reward, maze_dense
from oprl_cli.envs.tasks import MAZES, cell_xy, free_cells

M = MAZES["maze2d-medium"]
L, G = M.layout, M.goal
META = {"goal": list(G), "maze_map": list(L)}
#: the only route from the left half to the goal that keeps out of the region (RESULTS.md 4)
ROUTE = [(6, 1), (6, 2), (6, 3), (5, 3), (5, 4), (4, 4), (4, 5), (4, 6), (5, 6), (6, 6)]


def centre(*cells):
    return np.asarray([cell_xy(L, *c) for c in cells], np.float64)


def straight(p):
    return np.sqrt(((np.asarray(p)[:, :2] - np.asarray(G)) ** 2).sum(1))


def test_known_cells():
    d = dict(zip(ROUTE, geodesic_distance(centre(*ROUTE), L, G)))
    # straight line free: the goal's own column
    assert d[(6, 6)] == 0.0 and d[(5, 6)] == pytest.approx(1.0) and d[(4, 6)] == pytest.approx(2.0)
    # (4, 4) bends once, round the wall corner (2, -1): 2 * |(1.5, 0.5)|
    assert d[(4, 4)] == pytest.approx(2 * math.hypot(1.5, 0.5), abs=1e-3)
    # the dead end (6, 3): round (0, -2), (1, -1) and (2, -1)
    want = math.sqrt(0.5) + math.sqrt(2) + 1 + math.hypot(0.5, 1.5)
    assert d[(6, 3)] == pytest.approx(want, abs=1e-3)
    # the straight-line dead ends are far longer along the corridors
    s = dict(zip(ROUTE, straight(centre(*ROUTE))))
    assert d[(6, 3)] > s[(6, 3)] + 1.5 and d[(5, 4)] > s[(5, 4)] + 1.0
    # and along the route the corridor distance falls at every cell, the straight line does not
    dr = [d[c] for c in ROUTE]
    assert all(a > b_ for a, b_ in zip(dr, dr[1:]))
    sr = [s[c] for c in ROUTE]
    assert not all(a > b_ for a, b_ in zip(sr, sr[1:]))


def _points_in(cells, rng, n=400, margin=0.02):
    c = np.asarray(cells)[rng.integers(len(cells), size=n)]
    return centre(*map(tuple, c)) + rng.uniform(-0.5 + margin, 0.5 - margin, (n, 2))


def test_straight_line_where_free_and_never_shorter():
    rng = np.random.default_rng(0)
    goal_cell = _points_in([(6, 6)], rng)
    assert np.array_equal(geodesic_distance(goal_cell, L, G), straight(goal_cell))
    seen = _points_in([(4, 6), (5, 6), (6, 5)], rng)  # the straight line to the goal is free
    assert np.abs(geodesic_distance(seen, L, G) - straight(seen)).max() < 0.01
    anywhere = _points_in(free_cells(L), rng, 2000)
    d = geodesic_distance(anywhere, L, G)
    assert (d >= straight(anywhere) - 0.005).all()
    # the table's interpolation against the exact formula (largest on the ridges where two
    # routes tie)
    assert np.abs(d - exact_distance(anywhere, L, G)).max() < 0.025


def test_continuous_across_cells_and_closed_at_a_pinch():
    # a fine walk along the route's cell centres crosses 9 cell borders: D is 1-Lipschitz
    pts = np.concatenate([np.linspace(a, b_, 200, endpoint=False)
                          for a, b_ in zip(centre(*ROUTE[:-1]), centre(*ROUTE[1:]))])
    d = geodesic_distance(pts, L, G)
    step = np.sqrt((np.diff(pts, axis=0) ** 2).sum(1))
    assert (np.abs(np.diff(d)) <= step + 0.01).all()
    # walls (4, 3) and (5, 2) touch at the corner (-1, -1): no path between (4, 2) and (5, 3)
    # through it, though the two points are 0.14 apart
    a, c = geodesic_distance(np.array([[-1.05, -0.95], [-0.95, -1.05]]), L, G)
    assert a - c > 1.0
    # states are (x, y, vx, vy): only the position counts; points in a wall get a value
    s = np.array([[0.5, -1.5, 3.0, -2.0], [0.5, -1.5, 0.0, 0.0], [-0.5, -0.5, 0, 0]])
    d = geodesic_distance(s, L, G)
    assert d[0] == d[1] and np.isfinite(d).all()


def _route_grid(h=0.05):
    """Grid points (spacing h, off the cell borders) in the route's cells, and for each its
    8 neighbours' indices among them (-1: not a route point)."""
    k = np.arange(int(round(1 / h)))
    off = (k + 0.5) * h - 0.5
    pts = np.concatenate([centre(c) + np.stack(np.meshgrid(off, off, indexing="ij"), -1)
                          .reshape(-1, 2) for c in ROUTE])
    key = {tuple(np.round(p / h, 3)): i for i, p in enumerate(pts)}
    nb = np.full((len(pts), 8), -1)
    moves = [(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if dx or dy]
    for i, p in enumerate(pts):
        for j, (dx, dy) in enumerate(moves):
            nb[i, j] = key.get(tuple(np.round((p + h * np.array([dx, dy])) / h, 3)), -1)
    return pts, nb


def _local_maxima(r, nb):
    rn = np.where(nb >= 0, r[np.maximum(nb, 0)], -np.inf)
    return r >= rn.max(axis=1)


def test_reward_rises_all_along_the_region_free_route():
    pts, nb = _route_grid()
    s = np.concatenate([pts, np.zeros_like(pts)], 1)
    task = get_task_reward("medium-constrained")
    assert task.fn is b.medium_constrained
    r = task(s, None, s, META).astype(np.float64)
    assert not b.in_region(s).any()
    top = _local_maxima(r, nb)
    # the only local maxima are the 4 grid points round the goal (all at the same distance)
    assert top.sum() == 4 and (np.hypot(*(pts[top] - G).T) < 0.05).all()
    # the straight-line goal term (the task before) had its local maxima in the two dead ends
    old = maze_dense(s, None, s, META).astype(np.float64)
    cells = {(int(math.floor(4 - y)), int(math.floor(x + 4))) for x, y in pts[_local_maxima(old, nb)]}
    assert {(6, 3), (5, 4)} <= cells
    # means per cell, as the teacher's snippets see them: rising from (6, 3) into (5, 3) and
    # from (5, 4) into (4, 4)
    per = {c: r[i * 400:(i + 1) * 400].mean() for i, c in enumerate(ROUTE)}
    assert all(per[a] < per[b_] for a, b_ in zip(ROUTE, ROUTE[1:]))


def test_the_penalty_and_the_default_layout():
    inside = np.array([[0.0, 0.5, 0, 0], [-0.5, 0.2, 0, 0]])
    r = b.medium_constrained(inside, None, inside, {"goal": list(G)})
    d = geodesic_distance(inside, L, G)
    assert r == pytest.approx(np.exp(-d / b.GOAL_REACH) - b.CONSTRAINT_PENALTY, abs=1e-6)
    # without a maze_map in the metadata the medium maze is used
    assert np.array_equal(r, b.medium_constrained(inside, None, inside, META))


def test_the_goal_term_reaches_the_far_end_of_the_route():
    """GOAL_REACH: far from the goal the reward still rises by a visible amount per cell (with
    exp(-D), the task before, the whole bottom-left corridor (6,1)-(6,3) scored below 0.01 and
    rose by less than 0.01 across it), and any step in the region still scores below any step
    outside it."""
    d = geodesic_distance(centre(*ROUTE), L, G)
    s = np.concatenate([centre(*ROUTE), np.zeros((len(ROUTE), 2))], 1)
    r = b.medium_constrained(s, None, s, META).astype(np.float64)
    assert np.exp(-d[:3]).max() < 0.01 and np.exp(-d[2]) - np.exp(-d[0]) < 0.01
    assert r[0] > 0.1 and (np.diff(r) > 0.01).all()
    assert r[2] - r[0] > 0.05
    rng = np.random.default_rng(1)
    pts = _points_in(free_cells(L), rng, 4000)
    s = np.concatenate([pts, np.zeros_like(pts)], 1)
    r = b.medium_constrained(s, None, s, META)
    inside = b.in_region(s)
    assert inside.any() and r[inside].max() < r[~inside].min()
