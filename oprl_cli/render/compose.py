"""Putting snippet frames together: A|B side by side, labelled, animated in step; GIF and PNG.

Layout of a pair frame (``pair_layout``)::

    +-------------------+---+-------------------+
    | A          t 12/50|gap| B                 |   <- label bar, LABEL_H pixels
    +-------------------+---+-------------------+
    |  snippet A panel  |   |  snippet B panel  |
    +-------------------+---+-------------------+

The label bars are coloured (A blue, B orange) and carry the step counter; the panels below
them show exactly what the snippet renderer drew, so two equal snippets give two equal panels.
"""

from __future__ import annotations

import io
import os
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont, ImageSequence

#: colours of A and B everywhere (label bars, summary overlays)
COLOR_A = (31, 119, 180)
COLOR_B = (230, 120, 20)
LABEL_H = 28
GAP = 8
BG = (255, 255, 255)


@lru_cache(maxsize=16)
def font(size: int = 14) -> ImageFont.ImageFont:
    """DejaVu Sans when installed (it has Greek letters), else Pillow's bundled font."""
    for name in ("DejaVuSans.ttf", "DejaVuSansCondensed.ttf"):
        try:
            return ImageFont.truetype(name, size)
        except OSError:
            continue
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # pragma: no cover - Pillow without FreeType
        return ImageFont.load_default()


@dataclass(frozen=True)
class PairLayout:
    panel_w: int
    panel_h: int
    label_h: int = LABEL_H
    gap: int = GAP

    @property
    def width(self) -> int:
        return 2 * self.panel_w + self.gap

    @property
    def height(self) -> int:
        return self.label_h + self.panel_h

    def panel_box(self, side: int) -> tuple[int, int, int, int]:
        """(left, top, right, bottom) of panel A (side 0) or B (side 1) in the pair frame."""
        x0 = 0 if side == 0 else self.panel_w + self.gap
        return (x0, self.label_h, x0 + self.panel_w, self.label_h + self.panel_h)

    def label_box(self, side: int) -> tuple[int, int, int, int]:
        x0 = 0 if side == 0 else self.panel_w + self.gap
        return (x0, 0, x0 + self.panel_w, self.label_h)


def pair_layout(panel_size: tuple[int, int]) -> PairLayout:
    return PairLayout(int(panel_size[0]), int(panel_size[1]))


def _label_bar(draw: ImageDraw.ImageDraw, box, letter: str, color, right_text: str) -> None:
    draw.rectangle(box, fill=color)
    x0, y0, x1, y1 = box
    f = font(max(12, (y1 - y0) - 8))
    draw.text((x0 + 8, y0 + (y1 - y0) // 2), letter, fill=(255, 255, 255), font=f, anchor="lm")
    if right_text:
        fs = font(max(10, (y1 - y0) // 2))
        draw.text((x1 - 6, y0 + (y1 - y0) // 2), right_text, fill=(255, 255, 255), font=fs,
                  anchor="rm")


def side_by_side(frames_a: Sequence[Image.Image], frames_b: Sequence[Image.Image],
                 caption_a: str = "", caption_b: str = "") -> list[Image.Image]:
    """Pair frames: A left, B right, labelled, in step (the shorter one holds its last frame)."""
    if not frames_a or not frames_b:
        raise ValueError("both snippets need at least one frame")
    pw = max(frames_a[0].width, frames_b[0].width)
    ph = max(frames_a[0].height, frames_b[0].height)
    lay = pair_layout((pw, ph))
    n = max(len(frames_a), len(frames_b))
    out = []
    for t in range(n):
        im = Image.new("RGB", (lay.width, lay.height), BG)
        d = ImageDraw.Draw(im)
        step = f"t {t + 1}/{n}"
        for side, letter, col, cap in ((0, "A", COLOR_A, caption_a), (1, "B", COLOR_B, caption_b)):
            _label_bar(d, lay.label_box(side), letter, col, (cap + "  " if cap else "") + step)
        fa = frames_a[min(t, len(frames_a) - 1)]
        fb = frames_b[min(t, len(frames_b) - 1)]
        im.paste(fa.convert("RGB"), lay.panel_box(0)[:2])
        im.paste(fb.convert("RGB"), lay.panel_box(1)[:2])
        out.append(im)
    return out


def with_title(img: Image.Image, title: str, height: int = 22) -> Image.Image:
    """``img`` with a one-line title bar on top (for summaries)."""
    out = Image.new("RGB", (img.width, img.height + height), BG)
    d = ImageDraw.Draw(out)
    d.text((6, height // 2), title, fill=(40, 40, 40), font=font(max(10, height - 8)), anchor="lm")
    out.paste(img.convert("RGB"), (0, height))
    return out


# ---- encoding --------------------------------------------------------------------------------

def _palette_source(frames: Sequence[Image.Image]) -> Image.Image:
    """A strip of a few frames from which one palette for the whole animation is made."""
    idx = sorted({0, len(frames) // 2, len(frames) - 1})
    w, h = frames[0].size
    strip = Image.new("RGB", (w, h * len(idx)))
    for k, i in enumerate(idx):
        strip.paste(frames[i].convert("RGB"), (0, h * k))
    return strip


def quantize_frames(frames: Sequence[Image.Image], colors: int = 96) -> list[Image.Image]:
    """Palette images sharing one palette (equal RGB pixels map to equal indices)."""
    pal = _palette_source(frames).quantize(colors, method=Image.Quantize.MEDIANCUT)
    return [f.convert("RGB").quantize(palette=pal, dither=Image.Dither.NONE) for f in frames]


def gif_bytes(frames: Sequence[Image.Image], fps: float = 10.0, colors: int = 96,
              hold_last_s: float = 0.8) -> bytes:
    """An endlessly looping GIF of ``frames`` at ``fps`` (the last frame held a little longer)."""
    if not frames:
        raise ValueError("no frames")
    q = quantize_frames(frames, colors)
    ms = max(20, int(round(1000.0 / fps)))
    durations = [ms] * len(q)
    durations[-1] = ms + int(hold_last_s * 1000)
    buf = io.BytesIO()
    q[0].save(buf, format="GIF", save_all=True, append_images=q[1:], duration=durations,
              loop=0, optimize=False, disposal=1)
    return buf.getvalue()


def png_bytes(img: Image.Image) -> bytes:
    buf = io.BytesIO()
    img.convert("RGB").save(buf, format="PNG", optimize=False, compress_level=6)
    return buf.getvalue()


def write_bytes(path: Path, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; files for people are readable
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_gif(frames: Sequence[Image.Image], path: str | Path, fps: float = 10.0) -> Path:
    return write_bytes(Path(path), gif_bytes(frames, fps))


def write_png(img: Image.Image, path: str | Path) -> Path:
    return write_bytes(Path(path), png_bytes(img))


def read_gif_frames(path_or_bytes) -> list[np.ndarray]:
    """Decode a GIF into RGB arrays (H, W, 3), one per frame (for tests and tools)."""
    src = path_or_bytes
    if isinstance(src, (bytes, bytearray)):
        src = io.BytesIO(src)
    with Image.open(src) as im:
        return [np.asarray(f.convert("RGB")).copy() for f in ImageSequence.Iterator(im)]


# ---- small line plots (summaries, generic renderer) ------------------------------------------

@dataclass
class Series:
    y: np.ndarray
    color: tuple[int, int, int]
    width: int = 2


def line_plot(size: tuple[int, int], series: Sequence[Series], title: str = "",
              band: tuple[float, float] | None = None, cursor: int | None = None,
              ylim: tuple[float, float] | None = None, marks: bool = False) -> Image.Image:
    """A minimal line plot: x = step, shared y axis, optional shaded band and step cursor;
    ``marks``: each series' start a ring, its end a dot (as in the maze summaries)."""
    w, h = size
    im = Image.new("RGB", (w, h), BG)
    d = ImageDraw.Draw(im)
    f = font(11)
    left, right, top, bottom = 42, 6, 16 if title else 6, 14
    pw, ph = max(1, w - left - right), max(1, h - top - bottom)
    ys = [np.asarray(s.y, np.float64) for s in series if len(s.y)]
    n = max((len(y) for y in ys), default=1)
    if ylim is None:
        allv = np.concatenate(ys) if ys else np.zeros(1)
        lo, hi = float(np.min(allv)), float(np.max(allv))
        if band is not None:
            lo, hi = min(lo, band[0]), max(hi, band[1])
    else:
        lo, hi = ylim
    if hi - lo < 1e-9:
        lo, hi = lo - 1.0, hi + 1.0
    pad = 0.05 * (hi - lo)
    lo, hi = lo - pad, hi + pad

    def X(t):
        return left + (t / max(1, n - 1)) * pw

    def Y(v):
        return top + (1.0 - (v - lo) / (hi - lo)) * ph

    d.rectangle((left, top, left + pw, top + ph), outline=(200, 200, 200))
    if band is not None:
        d.rectangle((left + 1, Y(band[1]), left + pw - 1, Y(band[0])), fill=(232, 244, 232))
    if lo < 0 < hi:
        d.line((left, Y(0), left + pw, Y(0)), fill=(210, 210, 210))
    for s in series:
        y = np.asarray(s.y, np.float64)
        if len(y) == 1:
            d.ellipse((X(0) - 2, Y(y[0]) - 2, X(0) + 2, Y(y[0]) + 2), fill=s.color)
        elif len(y):
            pts = [(X(t), Y(v)) for t, v in enumerate(y)]
            d.line(pts, fill=s.color, width=s.width)
            if marks:
                (u0, v0), (u1, v1) = pts[0], pts[-1]
                d.ellipse((u0 - 4, v0 - 4, u0 + 4, v0 + 4), outline=s.color, width=2)
                d.ellipse((u1 - 3, v1 - 3, u1 + 3, v1 + 3), fill=shade(s.color, 1.0))
    if cursor is not None:
        d.line((X(cursor), top, X(cursor), top + ph), fill=(120, 120, 120))
    d.text((left - 4, top), f"{hi - pad:.3g}", fill=(90, 90, 90), font=f, anchor="ra")
    d.text((left - 4, top + ph), f"{lo + pad:.3g}", fill=(90, 90, 90), font=f, anchor="rd")
    d.text((left, top + ph + 2), "step", fill=(120, 120, 120), font=f, anchor="la")
    if title:
        d.text((left, 2), title, fill=(40, 40, 40), font=f, anchor="la")
    return im


def legend_ab(draw: ImageDraw.ImageDraw, xy: tuple[int, int], size: int = 12) -> None:
    """A small 'A ─  B ─' legend at ``xy``."""
    x, y = xy
    f = font(size)
    for letter, col in (("A", COLOR_A), ("B", COLOR_B)):
        draw.line((x, y + size // 2, x + 16, y + size // 2), fill=col, width=3)
        draw.text((x + 20, y + size // 2), letter, fill=col, font=f, anchor="lm")
        x += 44


def _stack(images: Sequence[Image.Image], gap: int, across: bool) -> Image.Image:
    """The images one after another (left to right when ``across``, else top to bottom),
    ``gap`` pixels of background between them."""
    long_side = sum(i.width if across else i.height for i in images) + gap * (len(images) - 1)
    short_side = max(i.height if across else i.width for i in images)
    out = Image.new("RGB", (long_side, short_side) if across else (short_side, long_side), BG)
    at = 0
    for i in images:
        out.paste(i.convert("RGB"), (at, 0) if across else (0, at))
        at += (i.width if across else i.height) + gap
    return out


def vstack(images: Sequence[Image.Image], gap: int = 4) -> Image.Image:
    return _stack(images, gap, across=False)


def hstack(images: Sequence[Image.Image], gap: int = 4) -> Image.Image:
    return _stack(images, gap, across=True)


# ---- paths with direction and speed -------------------------------------------------------------

def shade(color, t: float) -> tuple[int, int, int]:
    """``color`` at time fraction ``t`` in [0, 1]: pale (mixed 70 % with white) at the start,
    the colour itself at the middle, darker (mixed 35 % with black) at the end."""
    c = np.asarray(color, np.float64)
    t = float(min(1.0, max(0.0, t)))
    if t < 0.5:
        k = 0.7 * (1.0 - 2.0 * t)
        out = c + (255.0 - c) * k
    else:
        out = c * (1.0 - 0.35 * (2.0 * t - 1.0))
    return tuple(int(round(v)) for v in out)


def draw_path(d: ImageDraw.ImageDraw, px: np.ndarray, color, width: int = 3,
              arrows: int = 8, offset: float | None = None, radius: float = 4.0) -> None:
    """A path that shows its direction and speed: each step's segment shaded by time (pale
    start, dark end; :func:`shade`) and shifted a little to the left of its direction of travel
    (``offset`` pixels, default ``width``), so a path that comes back along itself shows both
    ways side by side instead of one stroke over the other; an arrowhead every
    ``len(px) / arrows`` steps (far apart where it moves fast, bunched where slow); the start
    a ring, the end a smaller filled dot (both visible where a path ends at its start)."""
    px = np.asarray(px, np.float64).reshape(-1, 2)
    n = px.shape[0]
    if n == 0:
        return
    off = float(width + 1 if offset is None else offset)
    seg = np.diff(px, axis=0)
    ln = np.hypot(seg[:, 0], seg[:, 1]) if n > 1 else np.zeros(0)
    # the left of the direction of travel in image coordinates (v grows downwards)
    nrm = np.zeros_like(seg)
    ok = ln > 1e-9
    nrm[ok] = np.stack([seg[ok, 1], -seg[ok, 0]], axis=1) / ln[ok, None]
    for i in range(n - 1):
        if not ok[i]:
            continue
        p0, p1 = px[i] + off * nrm[i], px[i + 1] + off * nrm[i]
        d.line((*p0, *p1), fill=shade(color, (i + 0.5) / max(1, n - 1)), width=width)
    size = max(7.0, 3.0 * width)
    # no more arrows than fit the path's length (a short path would be all arrowheads)
    arrows = min(int(arrows), int(float(ln.sum()) / (2.5 * size))) if n > 1 else 0
    if arrows > 0 and n > 2:
        every = max(1, int(round((n - 1) / float(arrows))))
        for i in range(every // 2, n - 1, every):
            # direction over a few steps around i (a still point has none: no arrow)
            j0, j1 = max(0, i - 1), min(n - 1, i + 2)
            v = px[j1] - px[j0]
            L = float(np.hypot(*v))
            if L < 1e-6:
                continue
            u = v / L
            left = np.array([u[1], -u[0]])
            tip = px[i] + off * left + u * size * 0.6
            base = tip - u * size
            tri = [tuple(tip), tuple(base + left * size * 0.55), tuple(base - left * size * 0.55)]
            d.polygon(tri, fill=shade(color, 0.5 + 0.5 * i / max(1, n - 1)),
                      outline=(255, 255, 255))
    # the start a ring larger than the end's dot, so both show where a path returns
    r = float(radius)
    u0, v0 = px[0]
    R = 1.6 * r
    d.ellipse((u0 - R, v0 - R, u0 + R, v0 + R), outline=color, width=2)
    u, v = px[-1]
    d.ellipse((u - r, v - r, u + r, v + r), fill=shade(color, 1.0), outline=(255, 255, 255))
