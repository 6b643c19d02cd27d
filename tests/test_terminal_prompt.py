"""The terminal prompt's face (oprl_cli.interactive.terminal) on a real pseudo-terminal: the
help wrapped to the width, the "saved / choosing the next pair" state shown at once, keys
pressed during that wait not taken as an answer to the pair not yet seen, and a header in
plain words."""

from __future__ import annotations

import fcntl
import os
import re
import struct
import termios
import threading
import time

import pytest

from oprl_cli.formats.common import Provenance
from oprl_cli.formats.labels import LABEL_A, LABEL_B, read_labels
from oprl_cli.interactive.session import (HELP, LabelStore, Pair, PairView, Progress, Session,
                                          StaticSource, run_session)
from oprl_cli.interactive.terminal import TerminalUI, Tty

from oprl_cli.interactive import terminal as _terminal


def acquisition_phrase(*a, **k):
    return _terminal.acquisition_phrase(*a, **k)

LINE = re.compile(r"\x1b\[(\d+);1H\x1b\[2K(?:\x1b\[[0-9;]*m)*(.*?)\x1b\[0m")


class Pty:
    """A pseudo-terminal of ``cols`` x ``rows``: the UI writes to the slave side, the test reads
    the master side and types into it."""

    def __init__(self, cols: int = 60, rows: int = 30):
        self.master, self.slave = os.openpty()
        fcntl.ioctl(self.slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        self.seen = ""

    def read(self, wait: float = 0.05) -> str:
        time.sleep(wait)
        out = b""
        while True:
            try:
                chunk = os.read(self.master, 65536)
            except BlockingIOError:
                break
            if not chunk:
                break
            out += chunk
        text = out.decode("utf-8", "replace")
        self.seen += text
        return text

    def wait_for(self, what: str, timeout: float = 10.0) -> str:
        end = time.monotonic() + timeout
        while what not in self.seen:
            if time.monotonic() > end:
                raise AssertionError(f"{what!r} never appeared; screen output: {self.seen[-800:]!r}")
            self.read(0.02)
        i = self.seen.index(what) + len(what)
        got, self.seen = self.seen[:i], self.seen[i:]
        return got

    def type(self, keys: str) -> None:
        os.write(self.master, keys.encode())

    def close(self):
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


@pytest.fixture
def pty(monkeypatch):
    monkeypatch.setenv("TERM", "xterm-256color")
    p = Pty()
    yield p
    p.close()


def view(k: int = 1, n: int = 3) -> PairView:
    return PairView(Pair(10 * k, 10 * k + 5, 5, k), Progress(k - 1, n, k - 1, 0, k))


def screen_lines(out: str) -> dict[int, str]:
    """Row -> text of every line the UI wrote (the last write of each row wins)."""
    rows = {}
    for m in LINE.finditer(out):
        rows[int(m.group(1))] = m.group(2)
    return rows


def test_help_is_wrapped_to_the_width_all_of_it_visible(pty):
    with Tty(pty.path) as tty:
        ui = TerminalUI(tty, "none")
        ui.start()
        v = view()
        ui.show(v)
        pty.read()
        ui.help(v)
        out = pty.read()
        ui.close()
    rows = screen_lines(out)
    assert rows and all(len(t) <= 59 for t in rows.values()), rows
    text = " ".join(t.strip() for _, t in sorted(rows.items()))
    assert HELP in text, text  # every word of the help, in order: nothing cut off
    assert sum("keys:" in t or "as you go" in t for t in rows.values()) == 2  # several lines


def test_wrap_breaks_at_spaces_within_the_width():
    from oprl_cli.interactive.terminal import wrap

    lines = wrap(HELP, 40)
    assert all(len(x) <= 40 for x in lines) and " ".join(lines) == HELP
    assert wrap("", 40) == [""]


def test_header_speaks_plain_words():
    from oprl_cli.reward.acquisition import ACQUISITION_REGISTRY

    for name in ACQUISITION_REGISTRY.builtin_names():  # every built-in speaks plain words
        phrase = acquisition_phrase(name)
        assert phrase and "-" not in phrase and "chosen by" not in phrase, (name, phrase)
    assert acquisition_phrase("ensem-dis") == "chosen where the reward models disagree most"
    assert acquisition_phrase("my-plugin") == "chosen by my-plugin"
    assert "in advance" in acquisition_phrase("ensem-dis", live=False)


def test_header_on_screen_has_the_phrase_not_the_acquisition_name(pty):
    with Tty(pty.path) as tty:
        ui = TerminalUI(tty, "none", title="oprl label \u00b7 maze2d-medium",
                        about=acquisition_phrase("ensem-dis"), live=True)
        ui.start()
        ui.show(view(7, 15))
        out = pty.read()
        ui.close()
    text = " ".join(t for _, t in sorted(screen_lines(out).items()))
    assert "pair 7 of 15" in text and "chosen where the reward models disagree most" in text
    assert "ensem-dis" not in text and "live" not in text


class SlowSource(StaticSource):
    """A static list whose next pair takes ``delay`` seconds to come (as a live refit does)."""

    def __init__(self, pairs, delay: float):
        super().__init__(pairs)
        self.delay = delay

    def after_answer(self, store, pair, label):
        time.sleep(self.delay)
        super().after_answer(store, pair, label)


def test_saved_shown_at_once_and_keys_pressed_while_waiting_are_not_an_answer(pty, tmp_path):
    """The answer to pair 1 is acknowledged on screen within a fraction of the 1.5 s the next
    pair takes; the key pressed again meanwhile does not answer pair 2, which gets the key typed
    after it is shown."""
    pairs = [Pair(0, 10, 5, 0), Pair(20, 30, 5, 1)]
    store = LabelStore(tmp_path / "l.h5", "ds.h5", "d" * 64, None, Provenance.make([], seed=0))
    session = Session(store, SlowSource(pairs, 1.5), "human:test")
    result = {}
    with Tty(pty.path) as tty:
        ui = TerminalUI(tty, "none", about=acquisition_phrase("ensem-dis"), live=True)
        ui.start()
        th = threading.Thread(target=lambda: result.setdefault("status",
                                                               run_session(session, ui)))
        th.start()
        try:
            pty.wait_for("pair 1 of 2")
            t0 = time.monotonic()
            pty.type("1")
            pty.wait_for("saved: A better")
            pty.wait_for("choosing the next pair")
            shown_after = time.monotonic() - t0
            assert len(store) == 1  # on disk before it says so
            pty.type("1")  # pressed again while waiting: must not answer pair 2
            pty.wait_for("pair 2 of 2")
            pty.wait_for("1 key pressed before this pair was shown")
            assert len(store) == 1
            pty.type("2")
            th.join(10)
        finally:
            if th.is_alive():
                pty.type("q")
                th.join(5)
        ui.close()
    assert result["status"] == "done"
    assert shown_after < 1.0  # at once, not after the 1.5 s wait
    got = read_labels(tmp_path / "l.h5")
    assert got.label.tolist() == [LABEL_A, LABEL_B] and ui.dropped_keys == 1


def test_plain_terminal_says_saved_and_drops_early_keys(monkeypatch, tmp_path):
    monkeypatch.setenv("TERM", "dumb")
    p = Pty(cols=50)
    try:
        with Tty(p.path) as tty:
            ui = TerminalUI(tty, "none", live=True)
            ui.saved(Pair(0, 10, 5), LABEL_B)
            out = p.read()
            assert "saved: B better" in out and "\x1b" not in out
            assert all(len(x) <= 49 for x in out.split("\r\n"))
            p.type("a")
            time.sleep(0.05)
            ui.show(view(2, 3))
            assert "1 key pressed before this pair was shown" in p.read()
            p.type("b")
            assert ui.next_action(view(2, 3)) == "B"
    finally:
        p.close()


def test_live_cli_header_and_saved_state(tmp_path):
    """The real `oprl label --interactive --active` on a pty: the header's plain words and the
    saved / choosing state after an answer, before the next pair."""
    pexpect = pytest.importorskip("pexpect")
    import signal
    import sys

    from conftest import run_cli

    ds = tmp_path / "umaze.h5"
    assert run_cli("collect", "maze2d-umaze", "--steps", "2000", "-o", ds).code == 0
    pool = tmp_path / "pool.h5"
    assert run_cli("pool", ds, "-o", pool, "--snippets", "16", "--pairs", "40", "--heldout",
                   "4", "--length", "20").code == 0
    lab = tmp_path / "live.h5"
    env = dict(os.environ, TERM="dumb", OPRL_IMAGES="none", PYTHONUNBUFFERED="1")
    for k in ("OPRL_TTY", "COLORTERM", "TMUX"):
        env.pop(k, None)
    c = pexpect.spawn(sys.executable, ["-m", "oprl_cli", "label", "--interactive", "--active",
                                       str(pool), "--acq", "ensem-dis", "-n", "2", "-o",
                                       str(lab)],
                      cwd=str(tmp_path), env=env, encoding="utf-8", timeout=120,
                      dimensions=(40, 100),
                      preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    c.expect("pair 1 of 2")
    c.expect("chosen where the reward models disagree most")
    c.expect("answer \\[")
    c.send("1")
    c.expect("saved: A better")
    c.expect("choosing the next pair")
    c.expect("pair 2 of 2")
    c.expect("answer \\[")
    c.send("2")
    c.expect(pexpect.EOF)
    c.close()
    assert c.exitstatus == 0
    assert read_labels(lab).label.tolist() == [LABEL_A, LABEL_B]
