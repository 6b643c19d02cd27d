"""Open-ended CartPole snippets drawn with Pillow (Gymnasium's renderer needs pygame).

Observations are ``(x, x_dot, theta, theta_dot)`` with theta = 0 upright and positive theta
tipping the pole towards +x (Gymnasium's convention). Nothing terminates in ``cartpole-free``:
the pole may swing below the track (the track sits mid-height, so a hanging pole is fully
visible) and the cart may leave the visible track: it is then drawn greyed at the edge, with an
arrow and its true position (``x=+4.3``), so the pole's motion stays visible. The tip of the
pole leaves a short fading trail so the direction of rotation reads at a glance. The marks at
+-2.4 on the track are Gymnasium's track limits. The summary adds, per snippet, the pole's
direction as a spiral out in time with arrows (:func:`angle_dial`): a windmill clockwise and
one counter-clockwise look different even when they overlap on the angle plot.
"""

from __future__ import annotations

import math

import numpy as np
from PIL import Image, ImageDraw

from oprl_cli.render.compose import (COLOR_A, COLOR_B, Series, draw_path, font, hstack,
                                     legend_ab, line_plot, vstack, with_title)

TRACK_LIMIT = 2.4
POLE_LEN = 1.0  # 2 * Gymnasium's half-length 0.5
HALF_VIEW = TRACK_LIMIT + POLE_LEN + 0.1  # visible: the track limits plus a pole's length
CART_W, CART_H = 0.44, 0.26
OFF_TRACK = HALF_VIEW - CART_W / 2 - 0.02  # beyond: drawn here, greyed, with an arrow
TIP_TRAIL = 8

SKY = (250, 250, 247)
TRACK = (80, 80, 80)
CART = (70, 90, 120)
CART_OFF = (170, 175, 185)
POLE = (200, 130, 60)
AXLE = (60, 60, 60)
TEXT = (70, 70, 70)


def wrap_deg(theta: float) -> float:
    return (math.degrees(theta) + 180.0) % 360.0 - 180.0


class CartPoleRenderer:
    name = "cartpole"

    def __init__(self, ds, size: int = 200):
        self.ds = ds
        w = int(size)
        self.size = (w, int(round(w * 0.5)))
        self.scale = w / (2 * HALF_VIEW)
        self.track_v = self.size[1] / 2
        self.obs = ds.observations
        self.background = self._background()

    def to_px(self, x: float, y: float) -> tuple[float, float]:
        return (self.size[0] / 2 + x * self.scale, self.track_v - y * self.scale)

    def _background(self) -> Image.Image:
        im = Image.new("RGB", self.size, SKY)
        d = ImageDraw.Draw(im)
        w, _ = self.size
        d.line((0, self.track_v, w, self.track_v), fill=TRACK, width=2)
        for lim in (-TRACK_LIMIT, TRACK_LIMIT, 0.0):
            u, v = self.to_px(lim, 0)
            k = 6 if lim else 3
            d.line((u, v - k, u, v + k), fill=TRACK, width=2)
        return im

    def _draw(self, im: Image.Image, state: np.ndarray, tips: list[tuple[float, float]]) -> None:
        d = ImageDraw.Draw(im)
        x, theta = float(state[0]), float(state[2])
        lim = OFF_TRACK
        off = abs(x) > lim
        xc = max(-lim, min(lim, x))
        # tip trail (fading dots)
        for i, (tu, tv) in enumerate(tips):
            a = (i + 1) / (len(tips) + 1)
            col = tuple(int(SKY[c] + (POLE[c] - SKY[c]) * a * 0.7) for c in range(3))
            r = 1.5 + 1.5 * a
            d.ellipse((tu - r, tv - r, tu + r, tv + r), fill=col)
        u0, v0 = self.to_px(xc - CART_W / 2, CART_H / 2)
        u1, v1 = self.to_px(xc + CART_W / 2, -CART_H / 2)
        d.rectangle((u0, v0, u1, v1), fill=CART_OFF if off else CART, outline=(30, 30, 30))
        pu, pv = self.to_px(xc, 0.0)
        tu, tv = self.to_px(xc + POLE_LEN * math.sin(theta), POLE_LEN * math.cos(theta))
        d.line((pu, pv, tu, tv), fill=POLE, width=max(3, int(self.scale * 0.09)))
        r = max(2.0, self.scale * 0.05)
        d.ellipse((pu - r, pv - r, pu + r, pv + r), fill=AXLE)
        f = font(11)
        if off:
            sgn = 1 if x > 0 else -1
            w, _ = self.size
            ay = self.track_v - CART_H * self.scale / 2 - 12
            ax = w - 4 if sgn > 0 else 4
            d.line((ax - sgn * 22, ay, ax, ay), fill=(190, 30, 30), width=2)
            d.polygon([(ax, ay), (ax - sgn * 7, ay - 4), (ax - sgn * 7, ay + 4)],
                      fill=(190, 30, 30))
            d.text((ax - sgn * 26, ay), f"x={x:+.1f}", fill=(190, 30, 30), font=f,
                   anchor="rm" if sgn > 0 else "lm")
        d.text((4, self.size[1] - 3), f"x {x:+.2f}  \u03b8 {wrap_deg(theta):+.0f}\u00b0",
               fill=TEXT, font=f, anchor="ld")

    def _tip_px(self, state: np.ndarray) -> tuple[float, float]:
        lim = OFF_TRACK
        xc = max(-lim, min(lim, float(state[0])))
        th = float(state[2])
        return self.to_px(xc + POLE_LEN * math.sin(th), POLE_LEN * math.cos(th))

    def frames(self, start: int, length: int) -> list[Image.Image]:
        obs = self.obs[int(start):int(start) + int(length)]
        tips: list[tuple[float, float]] = []
        out = []
        for s in obs:
            im = self.background.copy()
            self._draw(im, s, tips[-TIP_TRAIL:])
            tips.append(self._tip_px(s))
            out.append(im)
        return out

    def summary(self, start_a: int, start_b: int, length: int, **_) -> Image.Image:
        w = max(self.size[0] * 2, 320)
        ph = max(90, self.size[1])
        sa = self.obs[int(start_a):int(start_a) + int(length)]
        sb = self.obs[int(start_b):int(start_b) + int(length)]
        px = line_plot((w, ph), [Series(sa[:, 0], COLOR_A), Series(sb[:, 0], COLOR_B)],
                       title="cart position x (track limits shaded)",
                       band=(-TRACK_LIMIT, TRACK_LIMIT), marks=True)
        th = line_plot((w, ph), [Series(np.degrees(np.unwrap(sa[:, 2])), COLOR_A),
                                 Series(np.degrees(np.unwrap(sb[:, 2])), COLOR_B)],
                       title="pole angle \u03b8 in degrees, unwrapped (\u00b124\u00b0 shaded)",
                       band=(-24.0, 24.0), marks=True)
        ph2 = max(120, min(w // 2 - 4, 200))
        dials = hstack([angle_dial(sa[:, 2], COLOR_A, ph2, "A"),
                        angle_dial(sb[:, 2], COLOR_B, ph2, "B")], gap=8)
        out = with_title(vstack([px, th, dials]), "both snippets")
        legend_ab(ImageDraw.Draw(out), (out.width - 92, 5))
        return out


def angle_dial(theta: np.ndarray, color, size: int, letter: str = "") -> Image.Image:
    """The pole's direction over a snippet as a spiral: the pole tip's direction seen from the
    axle (up = upright, right = tipped towards +x), at a distance from the centre that grows with
    time (inner = start, outer = end), so turning the same way again and again draws separate
    turns rather than one circle over itself; drawn with
    :func:`~oprl_cli.render.compose.draw_path` (shaded by time, arrows evenly spaced in time,
    ring = start, dot = end): clockwise and counter-clockwise swings read at a glance."""
    im = Image.new("RGB", (size, size), (255, 255, 255))
    d = ImageDraw.Draw(im)
    c = size / 2.0
    R = size / 2.0 - 10
    d.ellipse((c - R, c - R, c + R, c + R), outline=(220, 220, 220))
    d.ellipse((c - 0.35 * R, c - 0.35 * R, c + 0.35 * R, c + 0.35 * R), outline=(235, 235, 235))
    d.line((c, c - R - 6, c, c - R + 6), fill=(120, 170, 120), width=2)  # upright
    th = np.asarray(theta, np.float64).reshape(-1)
    n = th.shape[0]
    if n:
        rad = R * (0.35 + 0.65 * np.arange(n) / max(1, n - 1))
        pts = np.stack([c + rad * np.sin(th), c - rad * np.cos(th)], axis=1)
        draw_path(d, pts, color, width=2, arrows=10, radius=4.0)
    f = font(11)
    d.text((4, 2), f"{letter} pole direction (up = upright)" if letter else
           "pole direction", fill=(60, 60, 60), font=f, anchor="la")
    d.text((4, size - 3), "inner = start, outer = end", fill=(120, 120, 120), font=f,
           anchor="ld")
    return im
