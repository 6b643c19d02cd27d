"""Rendering: frames of maze2d, cartpole and MuJoCo snippets, pair composition, GIF/PNG, CLI."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from conftest import run_cli
from oprl_cli.formats.dataset_type import Dataset
from oprl_cli.render import render_pair, renderer_for, renderer_kind
from oprl_cli.render.compose import (COLOR_A, COLOR_B, LABEL_H, pair_layout, read_gif_frames,
                                     side_by_side)

UMAZE = ["#####", "#GOO#", "###O#", "#OOO#", "#####"]


def _ds(obs, meta, infos=None, ep_len=None, discrete=False):
    T = obs.shape[0]
    tout = np.zeros(T, bool)
    if ep_len:
        tout[ep_len - 1::ep_len] = True
    tout[-1] = True
    acts = np.zeros(T, np.int64) if discrete else np.zeros((T, 2), np.float32)
    return Dataset(obs.astype(np.float32), acts, np.zeros(T, np.float32), np.zeros(T, bool), tout,
                   obs.astype(np.float32), infos or {}, meta)


def maze_ds(T=300):
    """A ball moving along the U-maze corridor: row 3 leftwards, up col 3, row 1 leftwards."""
    t = np.linspace(0, 1, T)
    x = np.where(t < 0.5, -1.0 + 2 * t * 2, 1.0)  # (-1,-1) -> (1,-1) then up to (1,1)
    y = np.where(t < 0.5, -1.0, -1.0 + (t - 0.5) * 4)
    obs = np.stack([x, y, np.gradient(x), np.gradient(y)], 1)
    infos = {"target": np.tile([[-1.0, 1.0]], (T, 1)).astype(np.float32)}
    return _ds(obs, {"task": "maze2d-umaze", "maze_map": UMAZE, "goal": [-1.0, 1.0]}, infos)


def cart_ds(T=200):
    x = np.linspace(-1.0, 5.0, T)  # leaves the visible track at the end
    th = np.linspace(0, 2 * math.pi, T)  # one full turn: the pole swings below the track
    obs = np.stack([x, np.gradient(x), th, np.gradient(th)], 1)
    return _ds(obs, {"task": "cartpole-free", "name": "cartpole-free"}, ep_len=200, discrete=True)


def halves(frame: np.ndarray, lay):
    a = lay.panel_box(0)
    b = lay.panel_box(1)
    return frame[a[1]:a[3], a[0]:a[2]], frame[b[1]:b[3], b[0]:b[2]]


def test_renderer_kind_from_metadata():
    assert renderer_kind(maze_ds(10)) == "maze"
    assert renderer_kind(cart_ds(10)) == "cartpole"
    plain = _ds(np.zeros((5, 3)), {"name": "something"})
    assert renderer_kind(plain) == "plot"
    assert renderer_kind(_ds(np.zeros((5, 17)), {"name": "halfcheetah-random"})) == "mujoco"


def test_maze_pair_frames_sizes_and_halves():
    ds = maze_ds()
    r = renderer_for(ds, 120)
    L = 40
    pr = render_pair(ds, 0, 150, L, size=120)
    lay = pair_layout(r.size)
    assert len(pr.frames) == L
    assert all(f.size == (lay.width, lay.height) for f in pr.frames)
    assert lay.width == 2 * r.size[0] + lay.gap and lay.height == r.size[1] + LABEL_H
    f = [np.asarray(x) for x in pr.frames]
    # different snippets -> different halves; the ball moves -> frames change over time
    a0, b0 = halves(f[-1], lay)
    assert (a0 != b0).any()
    assert (halves(f[0], lay)[0] != halves(f[-1], lay)[0]).any()
    # the same snippet twice -> identical halves in every frame (labels aside)
    same = render_pair(ds, 60, 60, L, size=120)
    for fr in same.frames:
        a, b = halves(np.asarray(fr), lay)
        assert np.array_equal(a, b)
    # label bars are the A and B colours
    assert tuple(f[0][2, 2]) == COLOR_A and tuple(f[0][2, lay.panel_box(1)[0] + 2]) == COLOR_B


def test_maze_marks_the_current_position():
    ds = maze_ds()
    r = renderer_for(ds, 160)
    frames = r.frames(0, 60)
    for t in (0, 30, 59):
        u, v = r.to_px(ds.observations[t, :2])[0].round().astype(int)
        px = np.asarray(frames[t])[v, u]
        assert px.max() < 60, f"step {t}: no position marker at the ball's pixel ({px})"
    # the trail: a pixel on the path at step 10 is painted (not free-floor colour) at step 59
    u, v = r.to_px(ds.observations[10, :2])[0].round().astype(int)
    assert tuple(np.asarray(frames[59])[v, u]) != tuple(np.asarray(r.background)[v, u])


def test_gif_round_trip_keeps_frames_and_halves(tmp_path):
    ds = maze_ds()
    r = renderer_for(ds, 100)
    lay = pair_layout(r.size)
    pr = render_pair(ds, 0, 150, 25, size=100, fps=10)
    dec = read_gif_frames(pr.gif)
    assert len(dec) == 25 and dec[0].shape == (lay.height, lay.width, 3)
    assert (halves(dec[-1], lay)[0] != halves(dec[-1], lay)[1]).any()
    same = read_gif_frames(render_pair(ds, 40, 40, 25, size=100).gif)
    for fr in same:
        a, b = halves(fr, lay)
        assert np.array_equal(a, b)


def test_summary_overlays_both_snippets():
    ds = maze_ds()
    s = np.asarray(renderer_for(ds, 120).summary(0, 150, 50))
    flat = s.reshape(-1, 3)
    for col in (COLOR_A, COLOR_B):
        assert (np.abs(flat.astype(int) - col).sum(1) < 10).sum() > 20, col


def test_cartpole_pole_below_track_and_off_track_arrow():
    ds = cart_ds()
    r = renderer_for(ds, 200)
    assert r.name == "cartpole"
    frames = r.frames(0, 200)
    assert len(frames) == 200 and frames[0].size == r.size
    from oprl_cli.render import cartpole as cp

    def count(img, col):
        a = np.asarray(img).reshape(-1, 3).astype(int)
        return int((np.abs(a - col).sum(1) < 20).sum())

    def pole_below(img):
        a = np.asarray(img)[int(r.track_v) + 6:].reshape(-1, 3).astype(int)
        return int((np.abs(a - cp.POLE).sum(1) < 20).sum())

    t_down = 100  # theta = pi: hanging straight down, cart still on the track
    assert abs(ds.observations[t_down, 2] - math.pi) < 0.05
    assert abs(ds.observations[t_down, 0]) < 2.4
    assert pole_below(frames[t_down]) > 10 and pole_below(frames[0]) == 0
    arrow = (190, 30, 30)
    assert count(frames[0], arrow) == 0  # x = -1: on the track
    assert ds.observations[-1, 0] > cp.OFF_TRACK and count(frames[-1], arrow) > 10


def test_cartpole_pair_halves():
    ds = cart_ds()
    r = renderer_for(ds, 160)
    lay = pair_layout(r.size)
    pr = side_by_side(r.frames(0, 20), r.frames(100, 20))
    a, b = halves(np.asarray(pr[5]), lay)
    assert (a != b).any()
    pr = side_by_side(r.frames(30, 20), r.frames(30, 20))
    a, b = halves(np.asarray(pr[5]), lay)
    assert np.array_equal(a, b)


@pytest.fixture(scope="module")
def cheetah_ds():
    import gymnasium as gym

    env = gym.make("HalfCheetah-v5")
    env.reset(seed=0)
    un = env.unwrapped
    rng = np.random.default_rng(0)
    obs, qp, qv = [], [], []
    for _ in range(60):
        obs.append(un._get_obs())
        qp.append(un.data.qpos.copy())
        qv.append(un.data.qvel.copy())
        env.step(rng.uniform(-1, 1, 6).astype(np.float32))
    spec = {"id": "HalfCheetah-v5", "kwargs": {}, "max_episode_steps": 1000}
    return _ds(np.array(obs), {"task": "halfcheetah-random", "env_spec": spec},
               {"qpos": np.array(qp), "qvel": np.array(qv)})


def test_mujoco_replays_qpos(cheetah_ds):
    r = renderer_for(cheetah_ds, 96)
    assert r.name == "mujoco" and not r.relative_x
    lay = pair_layout(r.size)
    pr = render_pair(cheetah_ds, 0, 30, 20, size=96)
    assert len(pr.frames) == 20 and pr.frames[0].size == (lay.width, lay.height)
    a, b = halves(np.asarray(pr.frames[10]), lay)
    assert (a != b).any()
    same = render_pair(cheetah_ds, 10, 10, 20, size=96)
    a, b = halves(np.asarray(same.frames[10]), lay)
    assert np.array_equal(a, b)
    # replaying the same state twice gives the same picture (nothing is simulated)
    f1 = np.asarray(r.frames(5, 3)[1])
    f2 = np.asarray(r.frames(5, 3)[1])
    assert np.array_equal(f1, f2)
    assert pr.summary.size[0] > 0


def test_mujoco_without_qpos_uses_observations(cheetah_ds):
    d = cheetah_ds
    ds = Dataset(d.observations, d.actions, d.rewards, d.terminals, d.timeouts,
                 d.next_observations, {}, d.meta)
    r = renderer_for(ds, 64)
    assert r.relative_x
    fr = r.frames(0, 5)
    assert len(fr) == 5 and fr[0].size == (64, 64)


# ---- the command --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def maze_queries(tmp_path_factory):
    d = tmp_path_factory.mktemp("render")
    ds = d / "umaze.h5"
    assert run_cli("collect", "maze2d-umaze", "--steps", "3000", "-o", ds).code == 0
    pool = d / "pool.h5"
    assert run_cli("pool", ds, "-o", pool, "--snippets", "20", "--pairs", "40",
                   "--heldout", "5", "--length", "30").code == 0
    q = d / "q.h5"
    assert run_cli("query", pool, "--acq", "random", "-n", "3", "-o", q).code == 0
    return q


def test_render_command_writes_one_gif_per_query(maze_queries, tmp_path):
    out = tmp_path / "gifs"
    r = run_cli("render", maze_queries, "-o", out, "--png", "--size", "96", "--fps", "20")
    assert r.code == 0, r.err
    assert r.out.strip() == str(out)
    gifs = sorted(out.glob("*.gif"))
    pngs = sorted(out.glob("*.png"))
    assert len(gifs) == 3 and len(pngs) == 3
    for g in gifs:
        fr = read_gif_frames(str(g))
        assert len(fr) == 30 and fr[0].shape[1] == 2 * 96 + pair_layout((96, 96)).gap
        assert os.path.getsize(g) < 300 * 1024
    # never overwrites without --force; bad input is one line, exit 2
    r = run_cli("render", maze_queries, "-o", out)
    assert r.code == 2 and "already exists" in r.err and len(r.err.strip().splitlines()) == 1
    assert run_cli("render", maze_queries, "-o", out, "--force", "-n", "1").code == 0
    pool = maze_queries.parent / "pool.h5"
    r = run_cli("render", pool, "-o", tmp_path / "x")
    assert r.code == 2 and "pool" in r.err and len(r.err.strip().splitlines()) == 1
    r = run_cli("render", "-o", tmp_path / "y", "--size", "96", input=f"{maze_queries}\n")
    assert r.code == 0 and r.out.strip() == str(tmp_path / "y")
