"""`oprl reward-map`: the learned reward and the true task reward drawn over a maze's plane."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from oprl_cli.envs.tasks import MAZES, cell_xy
from oprl_cli.render.reward_map import (GAP, TITLE_H, Panel, Path_, bin_means, colormap, draw_map,
                                        map_grid, map_layout, map_states)

LUT = colormap(np.linspace(0, 1, 256)).astype(np.float64)


def luminance(rgb) -> np.ndarray:
    rgb = np.asarray(rgb, np.float64)
    return 0.2126 * rgb[..., 0] + 0.7152 * rgb[..., 1] + 0.0722 * rgb[..., 2]


def lut_value(rgb, tol: float = 6.0) -> np.ndarray:
    """The colormap position (0..1) of each pixel colour; NaN for colours not on the map
    (walls, overlays)."""
    px = np.asarray(rgb, np.float64).reshape(-1, 3)
    d = np.sqrt(((px[:, None, :] - LUT[None]) ** 2).sum(-1))
    k = d.argmin(axis=1)
    t = k / 255.0
    t[d[np.arange(len(px)), k] > tol] = np.nan
    return t.reshape(np.asarray(rgb).shape[:-1])


def bin_pixels(img: np.ndarray, grid, lay, panel: int) -> np.ndarray:
    """(rows, cols, 3): the pixel at the centre of every bin of panel ``panel``."""
    x0, y0, _, _ = lay.panel_box(panel)
    R, C = grid.shape
    s = lay.panel_w / C
    u = (x0 + (np.arange(C) + 0.5) * s).astype(int)
    v = (y0 + (np.arange(R) + 0.5) * s).astype(int)
    return img[v][:, u]


def test_colormap_brightness_rises():
    lum = luminance(colormap(np.linspace(0, 1, 101)))
    assert (np.diff(lum) > 0).all()
    assert colormap(-1.0).tolist() == colormap(0.0).tolist()  # clipped


@pytest.mark.parametrize("name", ["maze2d-umaze", "maze2d-medium", "maze2d-open"])
def test_grid_follows_the_maze_coordinates(name):
    m = MAZES[name]
    g = map_grid(m.layout, per_cell=4)
    assert g.shape == (4 * m.height, 4 * m.width)
    cen = g.centres()
    for r, c in m.free_cells():
        x, y = cell_xy(m.layout, r, c)
        rows, cols = g.bin_of([[x, y]])
        assert (rows[0] // 4, cols[0] // 4) == (r, c)
        block = cen[4 * r:4 * r + 4, 4 * c:4 * c + 4].reshape(-1, 2)
        assert block.mean(axis=0) == pytest.approx([x, y])
        assert g.free()[rows[0], cols[0]]
    assert g.bin_of([[100.0, 0.0]])[0][0] == -1


def test_map_states_velocity_conventions():
    g = map_grid(MAZES["maze2d-umaze"].layout, per_cell=2)
    free = int(g.free().sum())
    # 40 states in one bin with distinct velocities, nothing elsewhere
    x, y = cell_xy(g.layout, 1, 1)
    obs = np.zeros((40, 4), np.float32)
    obs[:, 0], obs[:, 1] = x - 0.2, y + 0.2
    obs[:, 2] = np.arange(40)
    z = map_states(g, obs, velocity="zero")
    assert len(z.observations) == free and z.empty == 0
    assert (z.observations[:, 2:] == 0).all()
    d = map_states(g, obs, velocity="data", samples=8, seed=3)
    assert d.empty == free - 1 and len(d.observations) == 8 + free - 1
    b = g.bin_of([[x - 0.2, y + 0.2]])
    flat = b[0][0] * g.shape[1] + b[1][0]
    mine = d.observations[d.bins == flat]
    assert len(mine) == 8 and len(set(mine[:, 2].tolist())) == 8  # recorded velocities kept
    assert np.allclose(mine[:, :2], g.centres().reshape(-1, 2)[flat])  # moved to the centre
    again = map_states(g, obs, velocity="data", samples=8, seed=3)
    assert np.array_equal(again.observations, d.observations)
    # the bin value is the mean over its states
    m = bin_means(g, d.observations[:, 2], d.bins)
    assert m.ravel()[flat] == pytest.approx(mine[:, 2].mean())
    assert np.isnan(m[~g.free()]).all()


def test_heatmap_is_brightest_next_to_the_goal():
    m = MAZES["maze2d-medium"]
    g = map_grid(m.layout, per_cell=5)
    cen = g.centres()
    dist = np.sqrt(((cen - np.asarray(m.goal)) ** 2).sum(-1))
    vals = np.where(g.free(), np.exp(-dist), np.nan)
    img = np.asarray(draw_map(g, [Panel("a", -vals), Panel("b", vals)], size=240))
    lay = map_layout(g, 2, 240)
    assert img.shape[1] == 2 * 240 + GAP and img.shape[0] == lay.height
    for k, sign in ((0, -1), (1, 1)):
        lum = luminance(bin_pixels(img, g, lay, k))
        lum[~g.free()] = np.nan
        best = np.unravel_index(np.nanargmax(lum), lum.shape)
        worst = np.unravel_index(np.nanargmin(lum), lum.shape)
        near = np.unravel_index(np.nanargmin(np.where(g.free(), dist, np.nan)), dist.shape)
        far = np.unravel_index(np.nanargmax(np.where(g.free(), dist, np.nan)), dist.shape)
        assert (best, worst) == ((near, far) if sign > 0 else (far, near))


# ---- the command --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def medium(tmp_path_factory):
    """A small maze2d-medium dataset, an untrained reward model of it and a BC policy."""
    from oprl_cli import api
    from oprl_cli.formats.common import Provenance
    from oprl_cli.reward.model import RewardConfig, RewardModel, save_reward_model

    d = tmp_path_factory.mktemp("rmap")
    ds = api.collect("maze2d-medium", d / "med.h5", steps=4000, seed=0).path
    model = RewardModel.create(RewardConfig(members=2, hidden=(32, 16)), 4, 2, seed=1)
    rm = save_reward_model(model, d / "reward.h5", Provenance.make([], seed=1))
    pol = api.train_policy(ds, "bc", d / "bc.h5", length=30).path
    return d, ds, rm, pol


def test_reward_map_png_follows_the_rewards(cli, medium):
    from oprl_cli.reward.model import load_reward_model

    d, ds, rm, pol = medium
    out = d / "map.png"
    r = cli("reward-map", ds, "--model", rm, "--task", "maze-dense", "--policy", pol,
            "--episodes", "2", "--max-steps", "40", "--velocity", "zero", "--bins-per-cell", "5",
            "--size", "200", "--seed", "0", "-o", out, "--json")
    assert r.code == 0, r.err
    info = json.loads(r.out)
    assert info["output"] == str(out)
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape == (info["height"], info["width"], 3)
    m = MAZES["maze2d-medium"]
    g = map_grid(m.layout, per_cell=5)
    lay = map_layout(g, 2, 200, legend=["bc.h5"])
    assert (img.shape[1], img.shape[0]) == (lay.width, lay.height) == (2 * 200 + GAP,
                                                                        lay.height)
    assert lay.panel_h == 200 and img.shape[0] > TITLE_H + 200
    free = g.free()
    cen = g.centres()
    # true panel (maze-dense): the bin nearest the goal is the brightest
    lum = luminance(bin_pixels(img, g, lay, 1)).astype(np.float64)
    t_true = lut_value(bin_pixels(img, g, lay, 1))
    dist = np.sqrt(((cen - np.asarray(m.goal)) ** 2).sum(-1))
    near = np.unravel_index(np.nanargmin(np.where(free, dist, np.nan)), dist.shape)
    assert np.isfinite(t_true[near]) and t_true[near] == np.nanmax(t_true[free])
    assert lum[near] > np.nanpercentile(np.where(free, lum, np.nan), 95)
    # pixels follow the rewards: colour position vs the true and the model's reward per bin
    want_true = np.exp(-dist)
    model = load_reward_model(rm)
    obs = np.zeros((free.sum(), 4), np.float32)
    obs[:, :2] = cen[free]
    want_model = np.full(free.shape, np.nan)
    want_model[free] = model.mean_rewards(obs)
    t_model = lut_value(bin_pixels(img, g, lay, 0))
    for t, want in ((t_true, want_true), (t_model, want_model)):
        ok = free & np.isfinite(t)  # not under a drawn rollout or the goal ring
        assert ok.sum() > 0.7 * free.sum()
        lo, hi = want[free].min(), want[free].max()
        assert np.abs(t[ok] - (want[ok] - lo) / (hi - lo)).max() < 0.02
    # the panels' ranges and the rollouts are reported
    assert info["panels"][1]["max"] == pytest.approx(want_true[free].max(), rel=1e-5)
    assert [x["episode"] for x in info["rollouts"]] == [0, 1]
    assert all(x["steps"] == 40 for x in info["rollouts"])
    assert "final_distance" in info["rollouts"][0]
    # the rollout's episodes are those of `oprl eval --seeds 0`
    r = cli("eval", pol, "--episodes", "2", "--max-steps", "40", "--task", "maze-dense",
            "--json", "-o", d / "ev.h5")
    assert r.code == 0, r.err
    ev = json.loads(r.out)["summary"]
    assert ev["return"]["mean"] == pytest.approx(
        np.mean([x["return"] for x in info["rollouts"]]))


def test_reward_map_true_panel_alone_and_data_velocities(cli, medium):
    d, ds, _, _ = medium
    out = d / "orbit.png"
    r = cli("reward-map", ds, "--task", "medium-constrained", "-o", out, "--json")
    assert r.code == 0, r.err
    info = json.loads(r.out)
    assert len(info["panels"]) == 1 and info["velocity"] == "data"
    im = Image.open(out)
    assert im.size == (320, info["height"])
    assert info["panels"][0]["min"] < -0.5  # the constraint region's penalty
    r = cli("reward-map", ds, "--task", "medium-constrained", "-o", out)
    assert r.code == 2 and "already exists" in r.err


@pytest.mark.parametrize("args, words", [
    (["--velocity", "fast"], "--velocity"),
    (["--size", "10"], "--size"),
    (["--task", "no-such-task"], "no-such-task"),
    (["--task", "none"], "nothing to draw"),
    (["--episodes", "0", "--task", "maze-dense"], "--episodes"),
])
def test_reward_map_bad_options_one_line_exit_2(cli, medium, args, words):
    d, ds, _, _ = medium
    r = cli("reward-map", ds, *args, "-o", d / "bad.png")
    assert r.code == 2, r.err
    assert len(r.err.strip().splitlines()) == 1 and words in r.err
    assert not (d / "bad.png").exists()


def test_reward_map_refuses_a_non_maze_dataset_and_a_foreign_model(cli, medium, tmp_path):
    d, ds, _, _ = medium
    from oprl_cli.formats.common import Provenance
    from oprl_cli.reward.model import RewardConfig, RewardModel, save_reward_model

    cp = tmp_path / "cp.h5"
    assert cli("collect", "cartpole-free", "--steps", "400", "-o", cp).code == 0
    r = cli("reward-map", cp, "--task", "cartpole-balance", "-o", tmp_path / "x.png")
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1 and "not a maze" in r.err
    other = RewardModel.create(RewardConfig(members=1, hidden=(8,)), 6, 2, seed=0)
    p = save_reward_model(other, tmp_path / "r6.h5", Provenance.make([], seed=0))
    r = cli("reward-map", ds, "--model", p, "-o", tmp_path / "y.png")
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1 and "obs_dim" in r.err
    r = cli("reward-map", tmp_path / "missing.h5", "-o", tmp_path / "z.png")
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1


def test_legend_entries_never_overlap_or_leave_the_image():
    """Long policy names (``constrained-5+11x5-awr50.policy.h5``) take more than a third of the
    width: they flow onto more columns and rows instead of running into each other."""
    from oprl_cli.render.compose import font
    from oprl_cli.render.reward_map import legend_slots

    f = font(12)
    labels = ["constrained-5+11x5-awr50.policy.h5", "gt-awr50.policy.h5", "task-awr50.policy.h5",
              "a.h5", "b.h5", "c.h5", "d.h5", "x" * 400]
    width = 2 * 320 + GAP
    slots = legend_slots(labels, width, f)
    assert [t for _, _, t in slots][:7] == labels[:7]
    assert "…" in slots[7][2] and f.getlength(slots[7][2]) < width  # shortened, still there
    rows = {}
    for x, row, text in slots:
        rows.setdefault(row, []).append((x, x + 28 + f.getlength(text)))
    for spans in rows.values():
        assert all(a[1] <= b[0] for a, b in zip(spans, spans[1:]))  # no overlap in a row
        assert spans[-1][1] <= width
    assert sorted(rows) == list(range(len(rows))) and len(rows) >= 4  # wrapped, no empty row
    # the image is tall enough for every row, and three short labels still share one row
    g = map_grid(MAZES["maze2d-medium"].layout, per_cell=2)
    assert map_layout(g, 2, 320, legend=labels).legend_rows == len(rows)
    assert map_layout(g, 2, 320, legend=["a.h5", "b.h5", "c.h5"]).legend_rows == 1
    paths = [Path_(np.zeros((2, 2)), lab) for lab in labels]
    img = draw_map(g, [Panel("a", np.zeros(g.free().shape)), Panel("b", np.ones(g.free().shape))],
                   paths, size=320)
    assert img.height == map_layout(g, 2, 320, legend=labels).height
