"""Line plots drawn with Pillow (already a dependency): learning curves for ``oprl table``.

One function, :func:`line_plot`: a few series of ``(x, mean, se)`` points drawn as lines with
markers and a shaded mean ± SE band, axes with round-number ticks, axis labels, a title and a
legend. Enough for a learning curve; no matplotlib needed.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

# colour-blind-safe (Okabe-Ito) colours, one per series in order
COLOURS = [(0, 114, 178), (213, 94, 0), (0, 158, 115), (204, 121, 167), (230, 159, 0),
           (86, 180, 233), (0, 0, 0), (240, 228, 66)]


@dataclass
class Series:
    label: str
    x: Sequence[float]
    y: Sequence[float]
    se: Sequence[float | None] | None = None  # half-width of the band around y (None: no band)
    #: the band's lower and upper edges (e.g. a bootstrap 95 % interval); they win over ``se``
    lo: Sequence[float | None] | None = None
    hi: Sequence[float | None] | None = None

    def bands(self) -> list[tuple[float, float] | None]:
        """Per point, the band ``(low, high)`` or None."""
        out = []
        for i, y in enumerate(self.y):
            if self.lo is not None and self.hi is not None and self.lo[i] is not None and \
                    self.hi[i] is not None:
                out.append((float(self.lo[i]), float(self.hi[i])))
            elif self.se is not None and self.se[i] is not None and y is not None:
                out.append((float(y) - float(self.se[i]), float(y) + float(self.se[i])))
            else:
                out.append(None)
        return out


def nice_ticks(lo: float, hi: float, target: int = 6, min_step: float = 0.0) -> list[float]:
    """Round-number ticks (1, 2 or 5 times a power of ten apart, about ``target`` of them)
    covering [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError("ticks of a non-finite range")
    if hi <= lo:
        lo, hi = lo - 0.5, hi + 0.5
    raw = (hi - lo) / max(1, target)
    mag = 10 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1, 2, 5, 10)), key=lambda st: abs(math.log(st / raw)))
    step = max(step, min_step)
    first = math.floor(lo / step + 1e-9) * step
    ticks, t = [], first
    while t <= hi + step * 1e-9:
        ticks.append(round(t, 12))
        t += step
    if ticks[-1] < hi - 1e-12:
        ticks.append(round(ticks[-1] + step, 12))
    return ticks


def _fmt_tick(v: float, step: float) -> str:
    if step >= 1 and abs(v - round(v)) < 1e-9:
        return str(int(round(v)))
    digits = max(0, -int(math.floor(math.log10(step))))
    return f"{v:.{digits}f}"


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)  # Pillow's scalable built-in font
    except TypeError:  # pragma: no cover - very old Pillow
        return ImageFont.load_default()


def line_plot(series: Sequence[Series], path: str | os.PathLike, *, title: str = "",
              xlabel: str = "", ylabel: str = "", size: tuple[int, int] = (800, 520),
              hlines: Sequence[tuple[float, str]] = ()) -> Path:
    """Draw ``series`` into a PNG at ``path`` (written to a temp file and renamed).

    ``hlines``: horizontal reference lines ``(y, label)``, dashed grey (e.g. the GT policy's
    100). Points with a non-finite y are left out.
    """
    from PIL import Image, ImageDraw

    from oprl_cli.formats.common import atomic_path

    pts = [(float(x), float(y), b) for s in series
           for (x, y), b in zip(zip(s.x, s.y), s.bands())
           if y is not None and math.isfinite(float(y))]
    if not pts:
        raise ValueError("nothing to plot: no finite point")
    W, H = size
    scale = 2  # draw at twice the size and shrink: smooth lines without antialiasing support
    img = Image.new("RGB", (W * scale, H * scale), "white")
    d = ImageDraw.Draw(img, "RGBA")
    f_small, f_big = _font(13 * scale), _font(15 * scale)
    left, right, top, bottom = 78 * scale, 24 * scale, 44 * scale, 62 * scale
    legend_w = 0
    if series:
        legend_w = max(d.textlength(s.label, font=f_small) for s in series) + 44 * scale
        right += int(legend_w)
    xs = [p[0] for p in pts]
    ys = [p[1] for p in pts] + [v for p in pts if p[2] is not None for v in p[2]
                                if math.isfinite(v)] + [h[0] for h in hlines]
    whole = all(float(x).is_integer() for x in xs)  # e.g. numbers of labels: whole ticks
    xt, yt = nice_ticks(min(xs), max(xs), min_step=1.0 if whole else 0.0), \
        nice_ticks(min(ys), max(ys))
    x0, x1, y0, y1 = xt[0], xt[-1], yt[0], yt[-1]
    pw, ph = W * scale - left - right, H * scale - top - bottom

    def X(v):
        return left + (v - x0) / (x1 - x0) * pw

    def Y(v):
        return top + ph - (v - y0) / (y1 - y0) * ph

    grey, light = (90, 90, 90), (225, 225, 225)
    for t in yt:
        d.line([(left, Y(t)), (left + pw, Y(t))], fill=light, width=scale)
        s = _fmt_tick(t, yt[1] - yt[0] if len(yt) > 1 else 1.0)
        d.text((left - 8 * scale, Y(t)), s, fill=grey, font=f_small, anchor="rm")
    for t in xt:
        d.line([(X(t), top), (X(t), top + ph)], fill=light, width=scale)
        s = _fmt_tick(t, xt[1] - xt[0] if len(xt) > 1 else 1.0)
        d.text((X(t), top + ph + 8 * scale), s, fill=grey, font=f_small, anchor="mt")
    d.rectangle([left, top, left + pw, top + ph], outline=grey, width=scale)
    for yv, lab in hlines:
        n = 40
        for k in range(0, n, 2):
            d.line([(left + pw * k / n, Y(yv)), (left + pw * (k + 1) / n, Y(yv))],
                   fill=(120, 120, 120), width=2 * scale)
        if lab:
            d.text((left + 6 * scale, Y(yv) - 4 * scale), lab, fill=(100, 100, 100),
                   font=f_small, anchor="lb")
    for k, s in enumerate(series):
        c = COLOURS[k % len(COLOURS)]
        p = [(float(x), float(y), b) for (x, y), b in zip(zip(s.x, s.y), s.bands())
             if y is not None and math.isfinite(float(y))]
        p.sort(key=lambda q: (q[0], q[1]))
        band = [q for q in p if q[2] is not None and all(math.isfinite(v) for v in q[2])]
        if len(band) >= 2:
            poly = [(X(x), Y(e[1])) for x, y, e in band] + \
                [(X(x), Y(e[0])) for x, y, e in reversed(band)]
            d.polygon(poly, fill=c + (50,))
        if len(p) >= 2:
            d.line([(X(x), Y(y)) for x, y, _ in p], fill=c, width=3 * scale, joint="curve")
        r = 4 * scale
        for x, y, _ in p:
            d.ellipse([X(x) - r, Y(y) - r, X(x) + r, Y(y) + r], fill=c)
        ly = top + 10 * scale + k * 22 * scale
        lx = left + pw + 16 * scale
        d.line([(lx, ly), (lx + 20 * scale, ly)], fill=c, width=3 * scale)
        d.text((lx + 26 * scale, ly), s.label, fill=(20, 20, 20), font=f_small, anchor="lm")
    if title:
        d.text((left + pw / 2, 14 * scale), title, fill=(20, 20, 20), font=f_big, anchor="mt")
    if xlabel:
        d.text((left + pw / 2, H * scale - 12 * scale), xlabel, fill=(20, 20, 20),
               font=f_small, anchor="mb")
    if ylabel:
        tw = int(d.textlength(ylabel, font=f_small)) + 4 * scale
        lab = Image.new("RGBA", (tw, 20 * scale), (255, 255, 255, 0))
        ImageDraw.Draw(lab).text((2 * scale, 10 * scale), ylabel, fill=(20, 20, 20),
                                 font=f_small, anchor="lm")
        lab = lab.rotate(90, expand=True)
        img.paste(lab, (6 * scale, int(top + ph / 2 - lab.height / 2)), lab)
    img = img.resize((W, H), Image.LANCZOS)
    out = Path(path)
    with atomic_path(out) as tmp:
        img.save(tmp, format="PNG", optimize=True)
    return out
