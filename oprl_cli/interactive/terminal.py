"""The controlling terminal: keys, drawing and inline images, independent of stdin/stdout.

Like ``less`` and ``fzf``, the prompt talks to ``/dev/tty`` directly, so it works in a
pipeline (``oprl query ... | oprl label --interactive | oprl fit-reward``): stdin carries the
queries path, stdout the labels path, and the person's keys and the pictures go through the
terminal. Keys are read in cbreak mode (no echo, one key at a time; Ctrl-C still interrupts),
and the terminal's settings are restored on every exit path (normal, exception, SIGTERM, SIGHUP).

Inline images (:func:`detect_protocol`):

* ``kitty``: the kitty graphics protocol (kitty, Ghostty; ``KITTY_WINDOW_ID`` or
  ``TERM=xterm-kitty``); the animation is sent once and played by the terminal;
* ``iterm``: iTerm2's inline images (iTerm2, WezTerm; ``TERM_PROGRAM``/``LC_TERMINAL``): the GIF
  itself, animated by the terminal;
* ``sixel``: DEC sixel graphics, detected by a DA1 query (``ESC [ c``; attribute 4 in the
  reply) with a short timeout; animated by redrawing frames in place;
* ``blocks``: 24-bit colour half-block characters, for any terminal announcing truecolor
  (``COLORTERM``); coarse, animated by redrawing;
* ``none``: no picture in the terminal; the GIF is saved and its path printed (and opened with
  ``--viewer``).

``OPRL_IMAGES=kitty|iterm|sixel|blocks|none`` overrides the detection. Inside tmux/screen the
image protocols need passthrough, so detection stays at ``blocks``/``none`` there.
"""

from __future__ import annotations

import base64
import contextlib
import fcntl
import io
import os
import select
import shlex
import shutil
import signal
import struct
import subprocess
import tempfile
import termios
import textwrap
import time
import tty
import zlib
from pathlib import Path

import numpy as np
from PIL import Image

from oprl_cli.errors import OprlError
from oprl_cli.interactive.session import HELP, KEYMAP, KEYS_LINE, LABEL_SKIP, LABEL_TEXT
from oprl_cli.render import PairFutures, render_pair, renderer_for
from oprl_cli.render.compose import png_bytes, write_bytes, write_png
from oprl_cli.reward.acquisition import get_acquisition

PROTOCOLS = ("kitty", "iterm", "sixel", "blocks", "none")

ESC = "\x1b"
#: the longest a key wait blocks in one select() call: a signal (Ctrl-C, SIGTERM) that the
#: kernel delivers to another of the process's threads (torch's, a renderer's) does not
#: interrupt the main thread's select(), and Python runs the handler only when the main thread
#: next executes bytecode, so an unbounded wait could hold a Ctrl-C back forever
SIGNAL_POLL_S = 0.2
KEY_NAMES = {f"{ESC}[D": "left", f"{ESC}[C": "right", f"{ESC}[A": "up", f"{ESC}[B": "down",
             f"{ESC}OD": "left", f"{ESC}OC": "right", "\r": "enter", "\n": "enter",
             "\x7f": "backspace", "\x03": "ctrl-c", "\x04": "ctrl-d", ESC: "escape"}


class Terminated(Exception):
    """SIGTERM/SIGHUP arrived while the terminal was in raw mode."""


class Tty:
    """The controlling terminal, opened read-write (``/dev/tty`` unless ``path`` is given)."""

    def __init__(self, path: str | None = None):
        env = os.environ.get("OPRL_TTY")
        self.path = path or (env if env and env != "none" else None) or "/dev/tty"
        try:
            self.fd = os.open(self.path, os.O_RDWR | os.O_NOCTTY)
        except OSError as e:
            raise OprlError(f"cannot open the terminal {self.path} ({e.strerror}): the "
                            "interactive prompt needs a terminal for keys; use --oracle for a "
                            "simulated teacher") from e
        if not os.isatty(self.fd):
            os.close(self.fd)
            raise OprlError(f"{self.path} is not a terminal; the interactive prompt needs one "
                            "(use --oracle for a simulated teacher)")
        self._saved = None
        self._pending = ""
        self._old_handlers: dict = {}
        self.plain = os.environ.get("TERM", "") in ("", "dumb")

    # ---- modes -------------------------------------------------------------------------------
    def __enter__(self) -> "Tty":
        self._saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd, termios.TCSANOW)
        for sig in (signal.SIGTERM, signal.SIGHUP):
            try:
                self._old_handlers[sig] = signal.signal(sig, self._on_signal)
            except (ValueError, OSError):  # not the main thread
                pass
        if not self.plain:
            self.write(f"{ESC}[?25l")  # hide the cursor while drawing
        return self

    def _on_signal(self, signum, frame):
        raise Terminated(signal.Signals(signum).name)

    def restore(self) -> None:
        if self._saved is not None:
            try:
                if not self.plain:
                    self.write(f"{ESC}[0m{ESC}[?25h")
                termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            except (OSError, termios.error):
                pass
            self._saved = None
        for sig, h in self._old_handlers.items():
            with contextlib.suppress(ValueError, OSError, TypeError):
                signal.signal(sig, h)
        self._old_handlers = {}

    def __exit__(self, *exc) -> None:
        self.restore()

    def close(self) -> None:
        self.restore()
        with contextlib.suppress(OSError):
            os.close(self.fd)

    # ---- output ------------------------------------------------------------------------------
    def write(self, data: str | bytes) -> None:
        b = data.encode("utf-8", "replace") if isinstance(data, str) else data
        view = memoryview(b)
        while view:
            try:
                n = os.write(self.fd, view)
            except BlockingIOError:
                select.select([], [self.fd], [], 1.0)
                continue
            except InterruptedError:
                continue
            view = view[n:]

    def size(self) -> tuple[int, int, int, int]:
        """(columns, rows, width in pixels, height in pixels); pixels are 0 when unknown."""
        try:
            rows, cols, xp, yp = struct.unpack(
                "HHHH", fcntl.ioctl(self.fd, termios.TIOCGWINSZ, b"\0" * 8))
        except OSError:
            return 80, 24, 0, 0
        return cols or 80, rows or 24, xp, yp

    # ---- input -------------------------------------------------------------------------------
    def _read_available(self, timeout: float | None) -> bool:
        """Read what the terminal has within ``timeout`` seconds (None: up to SIGNAL_POLL_S;
        the callers loop); True when something was read."""
        timeout = SIGNAL_POLL_S if timeout is None else min(timeout, SIGNAL_POLL_S)
        try:
            r, _, _ = select.select([self.fd], [], [], timeout)
        except InterruptedError:
            return False
        if not r:
            return False
        data = os.read(self.fd, 1024)
        if not data:
            raise EOFError("the terminal closed")
        self._pending += data.decode("utf-8", "replace")
        return True

    def read_key(self, timeout: float | None = None) -> str | None:
        """One key: a character, or a name (``left``, ``right``, ``enter``, ``escape``, ...);
        None when ``timeout`` seconds pass without one."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._pending:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not self._read_available(left) and deadline is not None and \
                    time.monotonic() >= deadline:
                return None
        p = self._pending
        if p[0] == ESC:
            if len(p) == 1:  # a lone ESC, or the start of a sequence still arriving
                self._read_available(0.03)
                p = self._pending
            if len(p) >= 3 and p[1] in "[O":
                j = 2
                while j < len(p) and not (0x40 <= ord(p[j]) <= 0x7E):
                    j += 1
                seq = p[: j + 1]
                self._pending = p[j + 1:]
                return KEY_NAMES.get(seq, seq)
            self._pending = p[1:]
            return "escape"
        self._pending = p[1:]
        return KEY_NAMES.get(p[0], p[0])

    def flush_input(self) -> None:
        self._pending = ""
        with contextlib.suppress(OSError, termios.error):
            termios.tcflush(self.fd, termios.TCIFLUSH)

    def query(self, request: str, end: str, timeout: float = 0.25) -> str:
        """Send a terminal query and collect its reply up to ``end`` (empty on timeout).

        Keys typed meanwhile stay queued for :meth:`read_key`.
        """
        before = self._pending
        self._pending = ""
        self.write(request)
        deadline = time.monotonic() + timeout
        reply = ""
        while time.monotonic() < deadline:
            if self._read_available(max(0.0, deadline - time.monotonic())):
                i = self._pending.find(ESC)
                if i >= 0:
                    k = self._pending.find(end, i)
                    if k >= 0:
                        reply = self._pending[i:k + 1]
                        self._pending = self._pending[:i] + self._pending[k + 1:]
                        break
        self._pending = before + self._pending
        return reply


# ---- image protocols ---------------------------------------------------------------------------

def detect_protocol(tty: Tty | None, env: dict | None = None, da1_timeout: float = 0.25) -> str:
    """Which inline-image protocol the terminal speaks (see the module doc)."""
    env = dict(os.environ) if env is None else env
    want = env.get("OPRL_IMAGES", "").strip().lower()
    if want:
        if want in ("off", "no", "0", "false"):
            return "none"
        if want not in PROTOCOLS:
            raise OprlError(f"OPRL_IMAGES={want!r} is not one of {', '.join(PROTOCOLS)}")
        return want
    term = env.get("TERM", "")
    if term in ("", "dumb") or tty is None:
        return "none"
    multiplexed = bool(env.get("TMUX")) or term.startswith(("screen", "tmux"))
    prog = env.get("TERM_PROGRAM", "")
    if not multiplexed:
        if env.get("KITTY_WINDOW_ID") or term == "xterm-kitty" or prog.lower() == "ghostty" or \
                term == "xterm-ghostty":
            return "kitty"
        if prog in ("iTerm.app", "WezTerm") or env.get("LC_TERMINAL") == "iTerm2" or \
                env.get("WEZTERM_EXECUTABLE"):
            return "iterm"
        reply = tty.query(f"{ESC}[c", "c", da1_timeout)
        if reply.startswith(f"{ESC}[?"):
            attrs = reply[3:-1].split(";")
            if "4" in attrs[1:] or (attrs and attrs[0] == "4"):
                return "sixel"
    if env.get("COLORTERM", "").lower() in ("truecolor", "24bit"):
        return "blocks"
    return "none"


def _chunks(data: bytes, n: int = 4096):
    for i in range(0, len(data), n):
        yield data[i:i + n], i + n >= len(data)


def kitty_transmit(frames_rgb: list[np.ndarray], image_id: int, delay_ms: int,
                   cells: tuple[int, int] | None = None) -> bytes:
    """Kitty graphics: transmit and place frame 0, add the others as animation frames, loop.

    ``frames_rgb``: (H, W, 3) uint8 arrays. Raw RGB, zlib-compressed (``f=24,o=z``), sent in
    4096-byte base64 chunks; ``C=1`` keeps the cursor where it is.
    """
    out = io.BytesIO()
    h, w = frames_rgb[0].shape[:2]
    place = f",c={cells[0]},r={cells[1]}" if cells else ""
    for k, fr in enumerate(frames_rgb):
        payload = base64.standard_b64encode(zlib.compress(np.ascontiguousarray(fr).tobytes(), 1))
        first = True
        for chunk, last in _chunks(payload):
            m = 0 if last else 1
            if first:
                if k == 0:
                    ctrl = f"a=T,f=24,s={w},v={h},i={image_id},o=z,q=2,C=1{place},m={m}"
                else:
                    ctrl = f"a=f,f=24,s={w},v={h},i={image_id},o=z,z={delay_ms},q=2,m={m}"
                first = False
            else:
                ctrl = f"m={m}"
            out.write(f"{ESC}_G{ctrl};".encode() + chunk + f"{ESC}\\".encode())
    if len(frames_rgb) > 1:
        out.write(f"{ESC}_Ga=a,i={image_id},r=1,z={delay_ms},q=2{ESC}\\".encode())
        out.write(f"{ESC}_Ga=a,i={image_id},s=3,v=1,q=2{ESC}\\".encode())
    return out.getvalue()


def kitty_delete(image_id: int) -> bytes:
    return f"{ESC}_Ga=d,d=I,i={image_id},q=2{ESC}\\".encode()


def iterm_image(data: bytes, name: str = "pair.gif", width: str = "auto") -> bytes:
    """iTerm2 inline image (OSC 1337); a GIF is animated by the terminal."""
    b64 = base64.b64encode(data)
    nm = base64.b64encode(name.encode()).decode()
    return (f"{ESC}]1337;File=name={nm};size={len(data)};width={width};preserveAspectRatio=1;"
            f"inline=1:").encode() + b64 + b"\a"


def sixel_encode(rgb: np.ndarray, colors: int = 64) -> bytes:
    """DEC sixel data for an (H, W, 3) uint8 image (palette of up to ``colors``)."""
    im = Image.fromarray(rgb).quantize(colors, method=Image.Quantize.MEDIANCUT,
                                       dither=Image.Dither.NONE)
    idx = np.asarray(im, np.int16)
    pal = np.asarray(im.getpalette()[: 3 * colors], np.int32).reshape(-1, 3)
    h, w = idx.shape
    # P2 = 1: zero bits leave pixels as they are, so the colour passes of a band overlay
    out = [f"{ESC}P0;1;0q\"1;1;{w};{h}"]
    used = np.unique(idx)
    for c in used:
        r, g, b = (pal[c] * 100 + 127) // 255
        out.append(f"#{c};2;{r};{g};{b}")
    pad = (-h) % 6
    if pad:
        idx = np.concatenate([idx, np.full((pad, w), -1, np.int16)])
    weights = (1 << np.arange(6)).reshape(6, 1)
    for band in range(0, idx.shape[0], 6):
        blk = idx[band:band + 6]
        first = True
        for c in np.unique(blk[blk >= 0]):
            bits = ((blk == c) * weights).sum(0)  # (W,) 0..63
            # run-length encode
            change = np.flatnonzero(np.diff(bits)) + 1
            starts = np.concatenate([[0], change])
            ends = np.concatenate([change, [w]])
            parts = []
            for s, e in zip(starts.tolist(), ends.tolist()):
                ch = chr(63 + int(bits[s]))
                n = e - s
                parts.append(f"!{n}{ch}" if n > 3 else ch * n)
            out.append(("" if first else "$") + f"#{c}" + "".join(parts))
            first = False
        out.append("-")
    out.append(f"{ESC}\\")
    return "".join(out).encode()


def blocks_encode(rgb: np.ndarray, max_cols: int, max_rows: int) -> str:
    """The image as 24-bit colour upper-half blocks (one cell = 1 x 2 pixels), fitted into
    ``max_cols`` x ``max_rows`` cells. Lines end with a colour reset and CR LF."""
    h, w = rgb.shape[:2]
    scale = min(max_cols / w, (2 * max_rows) / h, 1.0)
    cw, ch = max(1, int(w * scale)), max(2, int(h * scale) // 2 * 2)
    small = np.asarray(Image.fromarray(rgb).resize((cw, ch), Image.Resampling.BOX))
    lines = []
    for y in range(0, ch, 2):
        top, bot = small[y], small[y + 1]
        parts = []
        last = None
        for x in range(cw):
            key = (tuple(top[x]), tuple(bot[x]))
            if key != last:
                (r1, g1, b1), (r2, g2, b2) = key
                parts.append(f"{ESC}[38;2;{r1};{g1};{b1};48;2;{r2};{g2};{b2}m")
                last = key
            parts.append("\u2580")
        lines.append("".join(parts) + f"{ESC}[0m")
    return "\r\n".join(lines) + "\r\n"


def open_viewer(cmd: str, path: str) -> None:
    """Run ``cmd path`` (or ``cmd`` with ``{}`` replaced by the path) in the background."""
    args = shlex.split(cmd)
    if not args:
        return
    args = [a.replace("{}", path) for a in args] if any("{}" in a for a in args) else args + [path]
    try:
        subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    except OSError as e:
        raise OprlError(f"--viewer {cmd!r} could not be started ({e.strerror})") from e


# ---- words for a labeller ----------------------------------------------------------------------

#: what each built-in acquisition means to the person answering (the header's plain words)
def acquisition_phrase(acq: str | None, live: bool = True) -> str:
    """Plain words for how the pairs were chosen (``ensem-dis`` -> "chosen where the reward
    models disagree most": the registered acquisition's ``phrase``); one without a phrase (a
    plugin's, or a name no longer registered) is named as "chosen by NAME". ``live=False``:
    pairs of a queries file, chosen before the session."""
    if not acq:
        return "from the queries file"
    try:
        phrase = get_acquisition(acq).phrase or f"chosen by {acq}"
    except OprlError:
        phrase = f"chosen by {acq}"
    return phrase if live else f"{phrase} (in advance)"


def wrap(text: str, width: int) -> list[str]:
    """``text`` in lines of at most ``width`` characters, broken at spaces (a longer word is
    broken inside); never an empty list."""
    width = max(10, int(width))
    return textwrap.wrap(text, width, break_on_hyphens=False) or [""]


# ---- the prompt ---------------------------------------------------------------------------------

class RenderCache(PairFutures):
    """Renders the terminal's pairs on one background thread, ahead of time; keeps the last few.
    ``want_gif`` also encodes the GIF in the background (for protocols that need it)."""

    def __init__(self, ds, size: int = 240, fps: float = 12.0, kind: str | None = None,
                 want_gif: bool = True, keep: int = 12, prepare=None):
        super().__init__(keep, "oprl-render")
        self.ds, self.size, self.fps = ds, size, fps
        self.renderer = renderer_for(ds, size, kind)
        self.want_gif = want_gif
        self.prepare = prepare  # called on each PairRender in the worker (pre-encoding)

    def _render(self, key):
        sa, sb, ln = key
        pr = render_pair(self.ds, sa, sb, ln, self.size, self.fps, renderer=self.renderer)
        if self.want_gif:
            pr.gif  # noqa: B018 - encode now, off the critical path
        if self.prepare is not None:
            self.prepare(pr)
        return pr

    def lazy(self, pair):
        f = self.future(pair)
        return lambda: f.result()


class TerminalUI:
    """Shows pairs on the terminal and turns keys into actions (see :mod:`..session`).

    Screen (not in plain mode), every part wrapped to the terminal's width: the header (which
    pair of how many, and in plain words how it was chosen: ``about``), the keys, the last
    message, then the picture below them. Plain mode (``TERM=dumb``): lines only, wrapped, no
    escape sequences.

    After an answer, :meth:`saved` says at once that it is on disk and (``live``) that the next
    pair is being chosen; keys pressed before the next pair is on screen are dropped (and
    counted in its message), so a key pressed again while waiting never answers a pair unseen.
    """

    IMAGE_ID = 4242

    def __init__(self, tty: Tty, protocol: str = "none", fps: float = 12.0,
                 gif_dir: str | None = None, viewer: str | None = None, title: str = "",
                 keep_gifs: bool = False, about: str = "", live: bool = False):
        self.tty = tty
        self.plain = tty.plain
        self.protocol = "none" if self.plain else protocol  # no escape sequences when dumb
        protocol = self.protocol
        self.fps = float(fps)
        self.viewer = viewer
        self.title = title
        self.about = about
        self.live = live
        self.keymap = KEYMAP
        self._msg_rows = (3, 1)  # (first row, rows) of the message area
        self.dropped_keys = 0  # keys pressed before their pair was on screen (all told)
        self._tmpdir = None
        if gif_dir is None and (protocol in ("none", "blocks") or viewer):
            self._tmpdir = tempfile.mkdtemp(prefix="oprl-label-")
            gif_dir = self._tmpdir
        self.gif_dir = gif_dir
        self.keep_gifs = keep_gifs or (gif_dir is not None and self._tmpdir is None)
        self._anim: list | None = None  # encoded frames for self-animated protocols
        self._anim_i = 0
        self._anim_next = 0.0
        self._view = None
        self._image_row = 5
        self.last_paths: list[str] = []
        self._started = False

    # ---- lifecycle -------------------------------------------------------------------------
    def start(self) -> None:
        if not self.plain and not self._started:
            self.tty.write(f"{ESC}[?1049h{ESC}[H{ESC}[2J")
        self._started = True

    def close(self) -> None:
        if self._started and not self.plain:
            if self.protocol == "kitty":
                self.tty.write(kitty_delete(self.IMAGE_ID))
            self.tty.write(f"{ESC}[0m{ESC}[?1049l")
        self._started = False
        if self._tmpdir and not self.keep_gifs:
            shutil.rmtree(self._tmpdir, ignore_errors=True)

    # ---- drawing ---------------------------------------------------------------------------
    def _width(self) -> int:
        return max(10, self.tty.size()[0] - 1)

    def _line(self, row: int, text: str, style: str = "", cut: bool = True) -> None:
        if cut:  # one screen line (paths are never cut: they wrap)
            text = text[: self._width()]
        self.tty.write(f"{ESC}[{row};1H{ESC}[2K{style}{text}{ESC}[0m")

    def header(self, view) -> str:
        """Which pair of how many, how it was chosen (plain words), and the title."""
        parts = [view.progress.text()]
        if self.about:
            parts.append(self.about)
        if self.title:
            parts.append(self.title)
        return " \u00b7 ".join(parts)

    def _drain_keys(self) -> int:
        """Drop the keys typed so far (before the pair is on screen); how many there were."""
        n = 0
        while self.tty.read_key(0.0) is not None:
            n += 1
        self.tty.flush_input()
        return n

    def show(self, view) -> None:
        self._view = view
        self._anim = None
        dropped = self._drain_keys()
        self.dropped_keys += dropped
        msg = view.message
        if dropped:
            msg = (msg + "; " if msg else "") + (
                f"{dropped} key{'s' if dropped != 1 else ''} pressed before this pair was "
                "shown: not taken, answer this pair")
        self._layout(view, msg)
        if self.plain:
            self.tty.write("answer [1/a 2/b = s u r ? q]: ")

    def _layout(self, view, msg: str, style: str = "", reopen: bool = True) -> None:
        """Draw the header, keys and ``msg`` (each wrapped) and the picture below them."""
        head = self.header(view)
        if self.plain:
            w = self._width()
            out = "\r\n" + "\r\n".join(wrap(head, w)) + "\r\n"
            if msg:
                out += "\r\n".join(wrap(msg, w)) + "\r\n"
            self.tty.write(out)
            self._draw_image(view, replay=not reopen)
            return
        if self.protocol == "kitty":
            self.tty.write(kitty_delete(self.IMAGE_ID))
        self.tty.write(f"{ESC}[H{ESC}[2J")
        w = self._width()
        row = 1
        for ln in wrap(head, w):
            self._line(row, ln, f"{ESC}[1m")
            row += 1
        for ln in wrap(KEYS_LINE, w):
            self._line(row, ln, f"{ESC}[2m")
            row += 1
        lines = wrap(msg, w) if msg else [""]
        self._msg_rows = (row, len(lines))
        for ln in lines:
            self._line(row, ln, style)
            row += 1
        self._image_row = row + 1  # one row for the saved-file line
        self._draw_image(view, replay=not reopen)

    def _draw_image(self, view, replay: bool = False) -> None:
        if view.render is None:
            return
        pr = view.render()
        proto = self.protocol
        cols, rows, xpix, ypix = self.tty.size()
        self.last_paths = []
        if self.gif_dir is not None:
            self._save(view, pr)
        if proto == "none" or self.plain:
            where = "  ".join(self.last_paths)
            txt = f"pair A|B: {where}" if where else ""
            if self.plain:
                self.tty.write(txt + "\r\n")
            else:
                self._line(self._image_row, txt, cut=False)
            if self.viewer and self.last_paths and not replay:
                open_viewer(self.viewer, self.last_paths[0])
            return
        self.tty.write(f"{ESC}[{self._image_row};1H")
        if proto == "iterm":
            self.tty.write(pr.extra.get("iterm") or iterm_image(pr.gif))
        elif proto == "kitty":
            if "kitty" not in pr.extra:
                self.prepare(pr)
            self.tty.write(pr.extra["kitty"])
        elif proto in ("sixel", "blocks"):
            self._anim = [None] * len(pr.frames)
            self._anim_frames = pr.frames
            self._anim_i = 0
            self._anim_next = 0.0
            self._fit = (cols, rows, xpix)
            self._tick()
        if self.viewer and self.last_paths and not replay:
            open_viewer(self.viewer, self.last_paths[0])
        if self.last_paths and proto in ("sixel", "blocks", "kitty", "iterm"):
            self._line(self._image_row - 1, f"saved: {self.last_paths[0]}", f"{ESC}[2m")

    def prepare(self, pr) -> None:
        """Encode what showing ``pr`` will need (runs in the render thread, ahead of time)."""
        proto = "none" if self.plain else self.protocol
        if proto == "kitty":
            frames = [np.asarray(f.convert("RGB")) for f in pr.frames]
            scale, cell = self._fit_scale(frames[0].shape[1], frames[0].shape[0])
            cells = None
            if scale < 1.0 and cell is not None:  # let the terminal scale it into the space
                cells = (max(1, int(frames[0].shape[1] * scale / cell[0])),
                         max(1, int(frames[0].shape[0] * scale / cell[1])))
            pr.extra["kitty"] = kitty_transmit(frames, self.IMAGE_ID, int(1000 / self.fps),
                                               cells)
        elif proto == "iterm":
            pr.extra["iterm"] = iterm_image(pr.gif)
        if self.gif_dir is not None:
            pr.extra["png"] = png_bytes(pr.summary)

    def _fit_scale(self, w: int, h: int) -> tuple[float, tuple[float, float] | None]:
        """Scale (<= 1) that fits a w x h pixel image below the header, and the cell size in
        pixels; (1, None) when the terminal does not report its pixel size."""
        cols, rows, xpix, ypix = self.tty.size()
        if not (xpix and ypix and cols and rows):
            return 1.0, None
        cw, ch = xpix / cols, ypix / rows
        avail_w = (cols - 1) * cw
        avail_h = max(1, rows - self._image_row - 1) * ch
        return min(1.0, avail_w / w, avail_h / h), (cw, ch)

    def _save(self, view, pr) -> None:
        p = view.pair
        stem = f"pair-{view.progress.position:04d}-rows{p.start_a}-{p.start_b}"
        d = Path(self.gif_dir)
        png = pr.extra.get("png")
        self.last_paths = [str(write_bytes(d / f"{stem}.gif", pr.gif)),
                           str(write_bytes(d / f"{stem}.png", png) if png is not None else
                               write_png(pr.summary, d / f"{stem}.png"))]

    def _encode(self, i: int):
        fr = np.asarray(self._anim_frames[i].convert("RGB"))
        cols, rows, xpix = self._fit
        if self.protocol == "sixel":
            s, _ = self._fit_scale(fr.shape[1], fr.shape[0])
            if s < 1.0:
                fr = np.asarray(Image.fromarray(fr).resize((max(1, int(fr.shape[1] * s)),
                                                            max(1, int(fr.shape[0] * s)))))
            return sixel_encode(fr)
        return blocks_encode(fr, max(10, cols - 1), max(4, rows - self._image_row - 1))

    def _tick(self) -> float | None:
        """Draw the next animation frame when due; seconds until the following one."""
        if not self._anim:
            return None
        now = time.monotonic()
        if now < self._anim_next:
            return self._anim_next - now
        i = self._anim_i
        if self._anim[i] is None:
            self._anim[i] = self._encode(i)
        self.tty.write(f"{ESC}7{ESC}[{self._image_row};1H")
        self.tty.write(self._anim[i])
        self.tty.write(f"{ESC}8")
        n = len(self._anim)
        fps = self.fps if self.protocol == "sixel" else min(self.fps, 8.0)
        delay = 1.0 / fps + (0.8 if i == n - 1 else 0.0)
        self._anim_i = (i + 1) % n
        self._anim_next = time.monotonic() + delay
        return delay

    def message(self, text: str, style: str = f"{ESC}[33m") -> None:
        """A message under the keys, wrapped to the width; when it needs more rows than the
        message area has, the screen is laid out again with the picture below it."""
        w = self._width()
        lines = wrap(text, w)
        if self.plain:
            self.tty.write("\r\n" + "\r\n".join(lines) + "\r\nanswer [1/a 2/b = s u r ? q]: ")
            return
        first, n = self._msg_rows
        if len(lines) > n and self._view is not None:
            self._layout(self._view, text, style, reopen=False)
            return
        for i in range(n):
            self._line(first + i, lines[i] if i < len(lines) else "", style)

    def help(self, view) -> None:
        """Every key, wrapped to the terminal's width (all of it visible)."""
        self.message(HELP, "")

    def saved(self, pair, label: int) -> None:
        """Called once the answer is on disk, before the next pair is chosen: say so at once
        (with --active the refit and choice of the next pair may take seconds)."""
        what = LABEL_TEXT.get(int(label), str(label))
        if not self.live:
            nxt = "next pair\u2026"
        elif int(label) == LABEL_SKIP:  # a skip refits nothing
            nxt = "choosing the next pair\u2026"
        else:
            nxt = "choosing the next pair (refitting the reward model on your answers)\u2026"
        text = f"saved: {what} \u00b7 {nxt} keys pressed meanwhile are not taken"
        if self.plain:
            self.tty.write("\r\n".join(wrap(text, self._width())) + "\r\n")
        else:
            self._anim = None  # the old pair's animation stops: it is answered
            self.message(text, f"{ESC}[32m")

    def replay(self, view) -> None:
        if self._anim:
            self._anim_i = 0
            self._anim_next = 0.0
            self._tick()
        else:
            if not self.plain:
                self.tty.write(f"{ESC}[{self._image_row};1H{ESC}[J")
            self._draw_image(view, replay=True)
        self.message("replaying")

    # ---- input -----------------------------------------------------------------------------
    def _key(self, timeout: float | None) -> str | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            wait = self._tick()
            if deadline is not None:
                left = max(0.0, deadline - time.monotonic())
                wait = left if wait is None else min(wait, left)
            k = self.tty.read_key(wait)
            if k is not None:
                return k
            if deadline is not None and time.monotonic() >= deadline:
                return None

    def next_action(self, view) -> str:
        while True:
            k = self._key(None)
            if k == "ctrl-c":
                raise KeyboardInterrupt
            act = self.keymap.get(k)
            if act is None:
                if k in ("enter", "escape", " "):
                    continue
                return "unknown"
            if self.plain:
                self.tty.write(f"{act}\r\n")
            return act

    def wait(self, seconds: float) -> str | None:
        """Show the pair for ``seconds`` (an oracle's thinking time); 'quit' if q is typed."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return None
            k = self._key(left)
            if k is not None and self.keymap.get(k) == "quit":
                return "quit"
            if k == "ctrl-c":
                raise KeyboardInterrupt
