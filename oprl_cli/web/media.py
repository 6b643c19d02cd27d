"""What the page plays: each snippet as a frame strip (a JPEG grid of its frames), and the pair's
static summary (a PNG from :mod:`oprl_cli.render`).

Why a frame strip and not a video file: the page plays the two snippets *in step*, scrubbed and
slowed down frame by frame, and one clock drawing frame ``i`` of both strips on two canvases is
exact, where two ``<video>`` elements drift apart and seek to the nearest key frame. It also
needs no encoder: Pillow in oprl's dependencies cannot write H.264, VP8/VP9 or AV1 (the codecs
Debian's Chromium plays), and an animated GIF/WebP in an ``<img>`` cannot be paused or
scrubbed. A strip of 50 maze frames at 240 px is ~60-150 KiB of JPEG.

Rendering runs on one background thread (MuJoCo's GL context belongs to the thread that made
it), ahead of time for the pairs about to be asked; the last ``keep`` pairs are cached.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass

from PIL import Image

from oprl_cli.render import PairFutures, png_bytes, renderer_for


@dataclass
class PairMedia:
    a: bytes  # JPEG frame strip of snippet A
    b: bytes
    summary: bytes  # PNG
    frames: int
    cols: int
    width: int
    height: int


def strip_cols(frames: int) -> int:
    """Columns of a frame strip's grid (rows follow)."""
    return max(1, min(10, int(frames)))


def frame_strip(frames, cols: int, quality: int = 85) -> tuple[bytes, int, int]:
    w, h = frames[0].size
    rows = math.ceil(len(frames) / cols)
    sheet = Image.new("RGB", (w * cols, h * rows), (255, 255, 255))
    for i, f in enumerate(frames):
        sheet.paste(f.convert("RGB"), ((i % cols) * w, (i // cols) * h))
    buf = io.BytesIO()
    sheet.save(buf, "JPEG", quality=quality)
    return buf.getvalue(), w, h


class MediaCache(PairFutures):
    """The page's media of each pair, rendered ahead on one thread; a failed render is retried."""

    def __init__(self, ds, size: int = 240, kind: str | None = None, keep: int = 48):
        super().__init__(keep, "oprl-media", retry_failed=True)
        self.ds, self.size, self.kind = ds, int(size), kind
        self._renderer = None

    def _render(self, key) -> PairMedia:
        if self._renderer is None:
            self._renderer = renderer_for(self.ds, self.size, self.kind)
        r = self._renderer
        sa, sb, ln = key
        fa, fb = r.frames(sa, ln), r.frames(sb, ln)
        summ = r.summary(sa, sb, ln, frames_a=fa, frames_b=fb)
        cols = strip_cols(len(fa))
        a, w, h = frame_strip(fa, cols)
        b, _, _ = frame_strip(fb, cols)
        return PairMedia(a, b, png_bytes(summ), len(fa), cols, w, h)

    def get(self, pair, timeout: float = 120.0) -> PairMedia:
        return self.future(pair).result(timeout)
