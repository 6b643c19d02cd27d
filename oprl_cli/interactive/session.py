"""The labelling session: what is asked, what an answer does, what is on disk. No terminal I/O.

A :class:`Session` joins three parts:

* a :class:`LabelStore`, the labels file: every answer rewrites it atomically (temporary file,
  fsync, rename, fsync of the folder) *before* the next pair is shown, so Ctrl-C, a kill or a
  crash never loses an answer and never leaves a broken file;
* a pair source: :class:`StaticSource` (a queries file, asked in order, resuming after the
  pairs the file already answers) or :class:`~oprl_cli.interactive.live.ActiveSource` (live
  active learning: the next pair is chosen by the model refitted with the answer just given);
* whoever answers: a person through a UI (:mod:`oprl_cli.interactive.terminal`), or a simulated
  teacher (:class:`OracleAnswerer`), which goes through exactly the same flow.

Actions (``KEYMAP``): ``1``/``a``/left arrow A better, ``2``/``b``/right arrow B better, ``=``
equal, ``s`` skip (recorded as label -1, so a resumed session does not ask again), ``u`` undo
(removes the last answer of this session's pairs from the file and asks that pair again),
``r`` replay, ``?`` help, ``q`` quit.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import getpass
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol

import numpy as np

from oprl_cli.errors import FormatError, OprlError
from oprl_cli.formats.labels import (LABEL_A, LABEL_B, LABEL_EQUAL, LABEL_NOT_GOLD, LABEL_SKIP,
                                     Labels, concat_labels, read_labels, take_labels,
                                     write_labels)
from oprl_cli.reward.teachers import teach
from oprl_cli.runtime import deferred_interrupt

KEYMAP = {"1": "A", "a": "A", "A": "A", "left": "A",
          "2": "B", "b": "B", "B": "B", "right": "B",
          "=": "equal", "s": "skip", "S": "skip", "u": "undo", "U": "undo", "backspace": "undo",
          "r": "replay", "R": "replay", "?": "help", "h": "help", "q": "quit", "Q": "quit",
          "ctrl-d": "quit"}
ANSWERS = {"A": LABEL_A, "B": LABEL_B, "equal": LABEL_EQUAL, "skip": LABEL_SKIP}
LABEL_TEXT = {LABEL_A: "A better", LABEL_B: "B better", LABEL_EQUAL: "equal",
              LABEL_SKIP: "skipped"}
HELP = ("keys: 1 or a (or left arrow) = A (left) is better; 2 or b (or right arrow) = B (right) "
        "is better; = equally good; s skip this pair; u undo the last answer; r replay; "
        "? this help; q quit (answers are saved as you go)")
KEYS_LINE = "[1/a] A better  [2/b] B better  [=] equal  [s] skip  [u] undo  [r] replay  " \
            "[?] help  [q] quit"


@dataclass(frozen=True)
class Pair:
    start_a: int
    start_b: int
    length: int
    pair_index: int = -1
    score: float = math.nan

    @property
    def key(self) -> tuple[int, int, int]:
        """Unordered identity: the same two snippets in either order are the same question."""
        a, b = int(self.start_a), int(self.start_b)
        return (min(a, b), max(a, b), int(self.length))


def row_key(labels: Labels, i: int) -> tuple[int, int, int]:
    a, b = int(labels.start_a[i]), int(labels.start_b[i])
    return (min(a, b), max(a, b), int(labels.length[i]))


def human_teacher() -> str:
    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = "unknown"
    return f"human:{user}"


# ---- the labels file ---------------------------------------------------------------------------

def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(str(path.parent or "."), os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def sidecar_path(labels_path: str | os.PathLike) -> Path:
    """The live session's settings file beside a labels file (``labels.h5.live.json``)."""
    p = Path(labels_path)
    return p.with_name(p.name + ".live.json")


class LabelStore:
    """The output labels file, kept in memory and rewritten whole after every change."""

    def __init__(self, path: str | os.PathLike, dataset: str, dataset_sha256: str,
                 pool_sha256: str | None, prov, command_note: str = "", replace: bool = False):
        """``replace`` (``--force``): start empty whatever the file holds; the first answer
        replaces the file atomically (the caller holds the labels lock)."""
        self.path = Path(path)
        self.prov = prov
        if replace:
            sidecar_path(self.path).unlink(missing_ok=True)  # its live session is over
        if self.path.exists() and not replace:
            lab = read_labels(self.path)
            if lab.dataset_sha256 != dataset_sha256:
                raise FormatError(self.path, f"holds labels for another dataset ({lab.dataset}, "
                                  f"SHA-256 {lab.dataset_sha256[:12]}...) than these queries "
                                  f"({dataset}, {dataset_sha256[:12]}...)",
                                  "write to another labels file with -o")
            self.labels = lab
            self.resumed = len(lab)
        else:
            self.labels = Labels.empty(dataset, dataset_sha256, pool_sha256)
            self.resumed = 0
        if len(self.labels) == 0:
            self.labels.pool_sha256 = pool_sha256
        self._pool_sha = pool_sha256
        self._history = list(self.labels.history)
        self._entry = None
        self.writes = 0

    def __len__(self) -> int:
        return len(self.labels)

    def answered_keys(self) -> set[tuple[int, int, int]]:
        return {row_key(self.labels, i) for i in range(len(self.labels))}

    def _write(self, labels: Labels) -> None:
        added = len(labels) - self.resumed
        if self._entry is None:
            self._entry = {"command": self.prov.command, "added": 0,
                           "created": _dt.datetime.now(_dt.timezone.utc).isoformat(
                               timespec="seconds")}
        self._entry["added"] = int(added)
        labels.history = self._history + [self._entry]
        with deferred_interrupt():
            write_labels(labels, self.path, self.prov)  # tmp + fsync + rename
            _fsync_dir(self.path)
            self.labels = labels
            self.writes += 1

    def add(self, pair: Pair, label: int, teacher: str, when: float | None = None,
            annotator: str | None = None, watch_s: float = float("nan"),
            gold: int = LABEL_NOT_GOLD) -> None:
        new = Labels(self.labels.dataset, self.labels.dataset_sha256, self._pool_sha,
                     [pair.start_a], [pair.start_b], [pair.length], [pair.pair_index], [label],
                     [teacher], [time.time() if when is None else when],
                     annotator=[teacher if annotator is None else annotator],
                     watch_s=[watch_s], gold=[gold])
        merged = concat_labels(self.labels, new, str(self.path))
        self._write(merged)

    def remove(self, i: int) -> None:
        lab = self.labels
        keep = np.ones(len(lab), bool)
        keep[i] = False
        out = take_labels(lab, keep)
        if i < self.resumed:
            self.resumed -= 1
        self._write(out)


# ---- pair sources ------------------------------------------------------------------------------

@dataclass
class Progress:
    done: int  # pairs handled (answered or skipped)
    total: int
    labels: int  # answered with a preference (A, B or equal)
    skipped: int
    position: int  # 1-based number of the pair on screen

    def text(self) -> str:
        s = f"pair {self.position} of {self.total} \u00b7 answered {self.done}/{self.total}"
        if self.skipped:
            s += f" ({self.skipped} skipped)"
        return s


class PairSource(Protocol):
    def current(self, store: LabelStore) -> Pair | None: ...
    def session_rows(self, store: LabelStore) -> list[int]: ...
    def progress(self, store: LabelStore) -> Progress: ...
    def after_answer(self, store: LabelStore, pair: Pair, label: int) -> None: ...
    def after_undo(self, store: LabelStore, pair: Pair, label: int) -> None: ...
    def upcoming(self, store: LabelStore, k: int) -> list[Pair]: ...


class StaticSource:
    """A fixed list of pairs (a queries file), asked in order; answered ones are passed over."""

    def __init__(self, pairs: list[Pair]):
        self.pairs = list(pairs)
        self.keys = {p.key for p in self.pairs}
        self._again: Pair | None = None  # the pair an undo brought back

    def _pending(self, store: LabelStore) -> list[Pair]:
        done = store.answered_keys()
        return [p for p in self.pairs if p.key not in done]

    def current(self, store):
        done = store.answered_keys()
        if self._again is not None and self._again.key not in done:
            return self._again
        self._again = None
        for p in self.pairs:
            if p.key not in done:
                return p
        return None

    def upcoming(self, store, k: int) -> list[Pair]:
        cur = self.current(store)
        rest = [p for p in self._pending(store) if cur is None or p.key != cur.key]
        return rest[:k]

    def session_rows(self, store):
        return [i for i in range(len(store.labels)) if row_key(store.labels, i) in self.keys]

    def progress(self, store):
        rows = self.session_rows(store)
        lab = store.labels.label[rows] if rows else np.zeros(0, np.int8)
        done = len({row_key(store.labels, i) for i in rows})
        skipped = int((lab == LABEL_SKIP).sum())
        return Progress(done, len(self.pairs), done - skipped, skipped,
                        min(done + 1, len(self.pairs)))

    def after_answer(self, store, pair, label):
        self._again = None

    def after_undo(self, store, pair, label):
        self._again = pair


# ---- the session --------------------------------------------------------------------------------

@dataclass
class Event:
    kind: str  # answered | undone | nothing-to-undo | replay | help | quit | unknown | done
    pair: Pair | None = None
    label: int | None = None
    text: str = ""


class Session:
    """What each action does; the UI only shows pairs and delivers actions."""

    def __init__(self, store: LabelStore, source, teacher: str,
                 clock: Callable[[], float] = time.time, annotator: str | None = None):
        self.store = store
        self.source = source
        self.teacher = teacher
        # the labels' `annotator`: the user's plain name for a person (`human:bob` -> `bob`)
        self.annotator = annotator or (teacher.split(":", 1)[1] if
                                       teacher.startswith("human:") else teacher)
        self.clock = clock
        self.answered_now = 0  # answers given in this run (not counting resumed ones)
        self.on_saved: Callable[[Pair, int], None] | None = None  # the answer is on disk

    def current(self) -> Pair | None:
        return self.source.current(self.store)

    def progress(self) -> Progress:
        return self.source.progress(self.store)

    @property
    def done(self) -> bool:
        return self.current() is None

    def apply(self, action: str, watch_s: float = math.nan) -> Event:
        pair = self.current()
        if action in ANSWERS:
            if pair is None:
                return Event("done")
            label = ANSWERS[action]
            self.store.add(pair, label, self.teacher, self.clock(),  # on disk before anything
                           annotator=self.annotator, watch_s=watch_s)
            self.answered_now += 1
            if self.on_saved is not None:  # say so before the next pair is chosen
                self.on_saved(pair, label)
            self.source.after_answer(self.store, pair, label)
            return Event("answered", pair, label, f"saved: {LABEL_TEXT[label]}")
        if action == "undo":
            rows = self.source.session_rows(self.store)
            if not rows:
                return Event("nothing-to-undo", pair, None, "nothing to undo")
            i = rows[-1]
            lab = self.store.labels
            back = Pair(int(lab.start_a[i]), int(lab.start_b[i]), int(lab.length[i]),
                        int(lab.pair_index[i]))
            label = int(lab.label[i])
            self.store.remove(i)
            self.answered_now = max(0, self.answered_now - 1)
            self.source.after_undo(self.store, back, label)
            return Event("undone", back, label, f"undone: {LABEL_TEXT[label]}; asking again")
        if action in ("replay", "help", "quit"):
            return Event(action, pair, None, HELP if action == "help" else "")
        return Event("unknown", pair, None, "")


# ---- who answers --------------------------------------------------------------------------------

class Answerer(Protocol):
    def next_action(self, view: "PairView") -> str: ...


@dataclass
class PairView:
    """Everything a UI needs to show the current pair."""

    pair: Pair
    progress: Progress
    title: str = ""
    message: str = ""
    render: Callable | None = None  # () -> oprl_cli.render.PairRender (cached)
    extra: dict = field(default_factory=dict)


class OracleAnswerer:
    """A simulated teacher answering in the prompt flow (``--interactive --oracle``).

    ``think_s`` waits before each answer (a person's watching time; the benchmark uses it);
    with a UI, the wait is spent showing the pair and a ``q`` typed meanwhile still quits.
    """

    def __init__(self, ds, cfg, seed: int = 0, think_s: float = 0.0, ui=None):
        self._teach = teach
        self.ds = ds
        self.cfg = cfg.validate()
        self.teacher = cfg.describe()
        self.seed = int(seed)
        self.think_s = float(think_s)
        self.ui = ui
        self.count = 0

    def label_for(self, pair: Pair, k: int) -> int:
        s = int(np.random.SeedSequence([self.seed & 0xFFFFFFFF, k, pair.start_a,
                                        pair.start_b]).generate_state(1)[0])
        return int(self._teach(self.ds, self.cfg, [pair.start_a], [pair.start_b], pair.length,
                               seed=s)[0])

    def next_action(self, view: PairView) -> str:
        k = view.progress.done
        label = self.label_for(view.pair, k)
        if self.ui is not None:
            act = self.ui.wait(self.think_s)
            if act == "quit":
                return "quit"
        elif self.think_s > 0:
            time.sleep(self.think_s)
        self.count += 1
        return {LABEL_A: "A", LABEL_B: "B", LABEL_EQUAL: "equal", LABEL_SKIP: "skip"}[label]


def run_session(session: Session, ui, answerer=None, title: str = "",
                render_for: Callable[[Pair], Callable] | None = None,
                prefetch: Callable[[list[Pair]], None] | None = None,
                on_shown: Callable[[Pair, float], None] | None = None) -> str:
    """Drive ``session`` until done or quit; returns ``"done"`` or ``"quit"``.

    ``ui``: ``show(view)``, ``next_action(view) -> str``, ``message(text)``, ``replay(view)``,
    ``help(view)``. ``answerer``: where actions come from (default: the UI, i.e. a person).
    ``render_for(pair)`` gives the view's lazy renderer; ``prefetch(pairs)`` may render ahead.
    ``on_shown(pair, seconds)`` receives the time from an answer to the next pair on screen.
    """
    answerer = answerer or ui
    session.on_saved = getattr(ui, "saved", None)
    msg = ""
    t_answer = None
    while True:
        pair = session.current()
        if pair is None:
            return "done"
        view = PairView(pair, session.progress(), title, msg,
                        render_for(pair) if render_for else None)
        ui.show(view)
        if t_answer is not None and on_shown is not None:
            on_shown(pair, time.perf_counter() - t_answer)
        t_answer = None
        t_shown = time.perf_counter()
        if prefetch is not None:
            with contextlib.suppress(Exception):
                prefetch(session.source.upcoming(session.store, 2))
        while True:
            action = answerer.next_action(view)
            if action in ANSWERS or action == "undo":
                t_answer = time.perf_counter()
                ev = session.apply(action, watch_s=t_answer - t_shown)
                if ev.kind == "nothing-to-undo":
                    ui.message(ev.text)
                    t_answer = None
                    continue
                msg = ev.text
                break
            if action == "quit":
                return "quit"
            if action == "replay":
                ui.replay(view)
            elif action == "help":
                ui.help(view)
            else:
                ui.message(f"unknown key; {KEYS_LINE}")


class HeadlessUI:
    """No terminal: one line per pair on stderr (an oracle run without a tty)."""

    def __init__(self, write: Callable[[str], None] | None = None):
        self._write = write or (lambda s: (sys.stderr.write(s + "\n"), sys.stderr.flush()))
        self.shown = 0

    def show(self, view: PairView) -> None:
        self.shown += 1
        msg = f" ({view.message})" if view.message else ""
        self._write(f"{view.progress.text()}: rows {view.pair.start_a} vs {view.pair.start_b}"
                    f"{msg}")

    def wait(self, seconds: float) -> str | None:
        if seconds > 0:
            time.sleep(seconds)
        return None

    def message(self, text: str) -> None:
        self._write(text)

    def replay(self, view) -> None:
        pass

    def help(self, view) -> None:
        self._write(HELP)

    def next_action(self, view) -> str:
        raise OprlError("no terminal to read keys from; use --oracle")
