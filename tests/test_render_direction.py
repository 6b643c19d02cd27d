"""Static summaries show direction and speed: a back-and-forth path renders its two directions
differently (each way on its own side of the track, shaded early -> late), a windmill one way
and the other way look different, and the line plots mark start and end."""

from __future__ import annotations

import types

import numpy as np

from oprl_cli.render.compose import COLOR_A

OPEN = ["#######", "#OOOOO#", "#OOGOO#", "#OOOOO#", "#######"]


def fake_ds(obs, meta=None):
    return types.SimpleNamespace(meta=meta or {}, observations=np.asarray(obs, np.float64),
                                 infos={}, source="synthetic")


def back_and_forth(n=50, y=0.6):
    """Left to right along y in n/2 steps, then right to left back along the same line."""
    x = np.concatenate([np.linspace(-1.5, 1.5, n // 2), np.linspace(1.5, -1.5, n - n // 2)])
    return np.stack([x, np.full(n, y), np.zeros(n), np.zeros(n)], axis=1)


def test_maze_summary_shows_both_ways_of_a_back_and_forth():
    from oprl_cli.render.maze import MazeRenderer

    other = np.stack([np.zeros(50), np.linspace(-1.5, -0.5, 50), np.zeros(50), np.zeros(50)],
                     axis=1)
    ds = fake_ds(np.concatenate([back_and_forth(), other]), {"maze_map": OPEN})
    r = MazeRenderer(ds, 200)
    im = r.summary(0, 50, 50)
    # the track's pixel row, and columns along its middle (away from markers and arrows)
    title_h = im.height - r._size(max(r.cell, 320.0 / (r.W - 2 * r.crop)))[1]
    c = max(r.cell, 320.0 / (r.W - 2 * r.crop))
    (u0, v), (u1, _) = r.to_px(np.array([[-0.9, 0.6], [0.9, 0.6]]), c)
    v = int(round(v)) + title_h
    cols = np.arange(int(u0), int(u1))
    a = np.asarray(im.convert("RGB"), np.int32)
    blue = a[..., 2] > a[..., 0] + 40  # A's colour, at any shade (not the floor or the grid)
    up, down = slice(v - 9, v), slice(v + 1, v + 10)
    # the way out and the way back are both visible along the track, one on each side ...
    assert blue[up][:, cols].any(0).mean() > 0.8 and blue[down][:, cols].any(0).mean() > 0.8
    # ... and they differ: the way out (early) pale, the way back (late) dark
    lum = a.sum(-1)
    out_lum = lum[up][:, cols][blue[up][:, cols]].mean()
    back_lum = lum[down][:, cols][blue[down][:, cols]].mean()
    assert out_lum > back_lum + 90, (out_lum, back_lum)


def test_draw_path_arrows_follow_speed_and_direction():
    from PIL import Image, ImageDraw

    from oprl_cli.render.compose import draw_path

    def arrows_x(px):
        im = Image.new("RGB", (400, 60), (255, 255, 255))
        draw_path(ImageDraw.Draw(im), px, (200, 0, 0), width=3, arrows=8, offset=0.0)
        return im

    # slow then fast along one line: arrowheads (evenly spaced in time) bunch where it is slow
    x = np.concatenate([np.linspace(20, 80, 40), np.linspace(80, 380, 41)[1:]])
    im = arrows_x(np.stack([x, np.full(x.size, 30.0)], 1))
    tall = (np.asarray(im, np.int32)[[22, 23, 24, 36, 37, 38]].sum(-1) < 600).any(0)
    left, right = tall[20:80].sum(), tall[80:380].sum()
    assert left / 60 > right / 300  # denser where slow


def test_cartpole_windmill_directions_differ():
    from oprl_cli.render.cartpole import CartPoleRenderer, angle_dial

    n = 60
    th = np.linspace(0, 4 * np.pi, n)
    cw, ccw = angle_dial(th, COLOR_A, 160), angle_dial(-th, COLOR_A, 160)
    a, b = np.asarray(cw, np.int32), np.asarray(ccw, np.int32)
    assert np.abs(a - b).sum() > 0
    # the mirror image of one is not the other: arrows and the left-side offset keep direction
    assert np.abs(a[:, ::-1] - b).sum() > 0
    obs = np.zeros((2 * n, 4))
    obs[:n, 2], obs[n:, 2] = th, -th
    s = CartPoleRenderer(fake_ds(obs), 200).summary(0, n, n)
    assert s.height > 2 * 90  # the dials are part of the summary


def test_line_plots_mark_start_and_end():
    from oprl_cli.render.compose import Series, line_plot

    y = np.linspace(0, 1, 30)
    plain = np.asarray(line_plot((200, 90), [Series(y, COLOR_A)]), np.int32)
    marked = np.asarray(line_plot((200, 90), [Series(y, COLOR_A)], marks=True), np.int32)
    assert np.abs(plain - marked).sum() > 0
