"""Several annotators on one labels file: who is asked what, what an answer does. No HTTP.

A :class:`Hub` is the labelling core of ``oprl label --serve`` (and of anything else that has
many answerers at once). It holds the :class:`~oprl_cli.interactive.session.LabelStore` (the
labels file, rewritten atomically and fsynced on every answer, *before* the answer is
acknowledged), and for every annotator their current pair. Rules:

* ``per_pair`` K: each pair is asked of K different annotators; a pair is never handed to two
  annotators at the same time unless K > 1 asks for it (then to at most K at once), and never
  twice to the same annotator;
* a pair source (a *picker*): :class:`StaticPicker` (a queries file, in order),
  :class:`SequentialPicker` (one person, live: the terminal prompt's own
  :class:`~oprl_cli.interactive.live.ActiveSource` with its Speculator, the exact sequential
  refit-and-pick) or :class:`RankedPicker` (a crowd, live: a background thread refits the
  reward model on every annotator's answers so far and ranks the pool; each annotator's next
  pair is the best ranked pair that nobody has or is answering: the look-ahead, so a next pair
  is ready at once);
* gold pairs (``--gold LABELS``) are mixed in at ``gold_rate`` per annotator (seeded), recorded
  with their gold answer in the labels' ``gold`` field, and not counted in the progress;
* undo removes the annotator's own last answer of this session and asks that pair again;
* resuming: answers already in the file count (a file begun at the terminal continues here,
  and the other way round).

Every method is thread-safe (one lock); the HTTP layer calls them from worker threads.
"""

from __future__ import annotations

import math
import threading
import time
import zlib
from dataclasses import dataclass

import numpy as np

from oprl_cli.errors import OprlError
from oprl_cli.formats.labels import LABEL_NOT_GOLD, LABEL_SKIP, Labels, take_labels
from oprl_cli.interactive.session import LABEL_TEXT, LabelStore, Pair, row_key


class HubError(OprlError):
    """A request the hub refuses; ``status`` is the HTTP status that fits."""

    status = 400

    def __init__(self, msg: str, status: int = 400):
        super().__init__(msg)
        self.status = status


@dataclass(frozen=True)
class Item:
    """A question the hub hands out: ``id`` is what a client answers (``q3``, ``p120``, ``g0``)."""

    id: str
    pair: Pair
    gold: int = LABEL_NOT_GOLD


def _stable(s: str) -> int:
    return zlib.crc32(s.encode())


# ---- pickers -----------------------------------------------------------------------------------

class StaticPicker:
    """The pairs of a queries file, asked in order."""

    def __init__(self, pairs: list[Pair]):
        self.items = [Item(f"q{i}", p) for i, p in enumerate(pairs)]
        self.target = len(self.items)  # distinct pairs to answer
        self.fitting = False

    def known(self) -> list[Item]:
        return self.items

    def new_item(self, taken: set, wait: bool = True, need: int = 0) -> Item | None:
        return None  # every item is known from the start

    def upcoming(self, taken: set, k: int) -> list[Item]:
        return [it for it in self.items if it.pair.key not in taken][:k]

    def answers_changed(self, labels: Labels) -> int:
        return 0

    def status(self) -> dict:
        return {"refitting": False}

    def close(self) -> None:
        pass


class RankedPicker:
    """Live active learning for many annotators: refit on everyone's answers, rank, hand out.

    A background thread refits (warm start, ``epochs``) whenever answers with a preference were
    added since the last fit, then scores the pool with the acquisition and keeps the best
    ``depth`` free pairs, best first. ``new_item`` pops the best one nobody has; it waits for a
    ranking only when there is none yet (the session's first pair), or up to ``fresh_wait_s``
    for a ranking that includes the answers given so far (one annotator then gets the pair
    chosen with the answer they just gave, as at the terminal; with many, nobody waits long).
    """

    def __init__(self, learner, labels: Labels, target: int, depth: int = 128,
                 fresh_wait_s: float = 0.5, log=None):
        self.learner = learner
        self.target = int(target)
        self.depth = int(depth)
        self.fresh_wait_s = float(fresh_wait_s)
        # a fresher ranking is worth waiting for only when a model chooses (not random picks)
        self.adaptive = bool(learner.needs_model or learner.model0 is not None)
        self.log = log or (lambda s: None)
        self._cv = threading.Condition()
        self._labels = labels
        self._version = 0  # +1 per change of the answers
        self._fitted_version = -1
        self._model = None
        self._have_model = False
        self._ranking: list[int] = []
        self._items: dict[int, Item] = {}
        self.fitting = False
        self.exhausted = False  # every pool pair is answered or handed out
        self.refits = 0
        self.rankings = 0
        self.cycle_s: list[float] = []
        self.error: BaseException | None = None
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="oprl-refit", daemon=True)
        self._thread.start()

    def resume(self, labels: Labels, first_row: int) -> None:
        """Know the pool pairs the session's rows (from ``first_row``) answered already."""
        lab = labels
        asked = None
        with self._cv:
            for i in range(first_row, len(lab)):
                if int(lab.gold[i]) != LABEL_NOT_GOLD:
                    continue
                idx = int(lab.pair_index[i])
                if idx < 0 or (lab.pool_sha256 and self.learner.pool.sha256
                               and lab.pool_sha256 != self.learner.pool.sha256):
                    if asked is None:
                        asked = take_labels
                    hit = np.flatnonzero(self.learner.asked_of(asked(lab, [i])))
                    if hit.size == 0:
                        continue
                    idx = int(hit[0])
                if idx not in self._items:
                    self._items[idx] = Item(f"p{idx}", self.learner.pair(idx))

    def known(self) -> list[Item]:
        with self._cv:
            return list(self._items.values())

    def item_for(self, idx: int) -> Item:
        with self._cv:
            it = self._items.get(idx)
            if it is None:
                it = Item(f"p{idx}", self.learner.pair(idx))
                self._items[idx] = it
            return it

    def answers_changed(self, labels: Labels) -> int:
        """New answers: refit and re-rank; returns the version a ranking must reach to
        include them."""
        with self._cv:
            self._labels = labels
            self._version += 1
            self._cv.notify_all()
            return self._version

    def _run(self):
        while True:
            with self._cv:
                while not self._stop and self._fitted_version == self._version:
                    self._cv.wait()
                if self._stop:
                    return
                labels, version = self._labels, self._version
                self.fitting = True
            t0 = time.perf_counter()
            try:
                step = len(labels)
                if not self._have_model:
                    model = self.learner.start_model(labels, step)
                elif (labels.label != LABEL_SKIP).any() and self._model is not None:
                    model = self.learner.refit(self._model, labels, step)
                elif self._model is None:
                    model = self.learner.start_model(labels, step)
                else:
                    model = self._model
                asked = self.learner.asked_of(labels)
                with self._cv:
                    for idx in self._items:  # handed out already: never ranked again
                        asked[idx] = True
                ranking = self.learner.pick_many(model, asked, step, self.depth)
                self.exhausted = bool(asked.all())
            except BaseException as e:  # noqa: BLE001 - reported to whoever waits
                with self._cv:
                    self.error = e
                    self.fitting = False
                    self._fitted_version = version
                    self._cv.notify_all()
                self.log(f"refit failed: {e}")
                continue
            with self._cv:
                self._model, self._have_model = model, True
                self._ranking = ranking
                self._fitted_version = version
                self.fitting = self._version != version
                self.rankings += 1
                self.cycle_s.append(time.perf_counter() - t0)
                self._cv.notify_all()

    def new_item(self, taken: set, wait: bool = True, need: int = 0) -> Item | None:
        """The best ranked pool pair whose key is not in ``taken``; None when none is ready.
        ``need``: the version (of :meth:`answers_changed`) that includes the asker's last
        answer; a ranking that old or newer is *fresh* for them."""
        with self._cv:
            recent = self.cycle_s[-3:]
        # wait for the refit that includes the latest answers only when refits are quick
        # enough to arrive within fresh_wait_s (one person: as at the terminal); with a slow
        # model or many annotators the look-ahead ranking answers at once
        quick = self.adaptive and bool(recent) and float(np.median(recent)) <= self.fresh_wait_s
        deadline = time.monotonic() + (self.fresh_wait_s if quick else 0.0)
        with self._cv:
            while True:
                fresh = self._fitted_version >= need
                if self._have_model and (fresh or time.monotonic() >= deadline or not wait):
                    while self._ranking:
                        idx = self._ranking.pop(0)
                        if idx in self._items:
                            continue
                        it = Item(f"p{idx}", self.learner.pair(idx))
                        if it.pair.key in taken:
                            continue
                        self._items[idx] = it
                        return it
                    if fresh or not wait:
                        return None
                if self._stop or not wait:
                    return None
                left = deadline - time.monotonic()
                self._cv.wait(timeout=max(0.05, left) if self._have_model else 1.0)
                if self.error is not None and not self._have_model:
                    raise OprlError(f"the first fit failed: {self.error}")

    def upcoming(self, taken: set, k: int) -> list[Item]:
        with self._cv:
            idx = [i for i in self._ranking if i not in self._items][:k]
        return [Item(f"p{i}", self.learner.pair(i)) for i in idx]

    def status(self) -> dict:
        with self._cv:
            return {"refitting": bool(self.fitting or self._fitted_version != self._version),
                    "refits": self.refits, "rankings": self.rankings}

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        self._thread.join(60.0)


class SequentialPicker:
    """Live active learning for one annotator: exactly the terminal's sequence.

    Wraps the prompt's :class:`~oprl_cli.interactive.live.ActiveSource` (the
    :class:`~oprl_cli.interactive.live.LiveLearner` and its
    :class:`~oprl_cli.interactive.live.Speculator`, which computes the successor of each
    possible answer while the pair is watched): every pair shown is the one a sequential
    refit-and-pick from the answers so far chooses, as at the terminal. The transition for an
    answer runs when the next pair is asked for, so the answer's "saved" comes first.
    """

    def __init__(self, source, store: LabelStore):
        self.src = source
        self.store = store
        self.target = int(source.n)
        self._items: dict[int, Item] = {}
        self._pending: tuple | None = None  # (pair, label) answered, not yet transitioned
        self.fitting = False
        self.cycle_s: list[float] = []

    def known(self) -> list[Item]:
        return list(self._items.values())

    def _item(self, p: Pair) -> Item:
        it = self._items.get(p.pair_index)
        if it is None:
            it = Item(f"p{p.pair_index}", Pair(p.start_a, p.start_b, p.length, p.pair_index))
            self._items[p.pair_index] = it
        return it

    def on_answer(self, item: Item, label: int) -> None:
        self._pending = (item.pair, int(label))

    def on_undo(self, item: Item | None, label: int) -> None:
        if self._pending is not None and item is not None and \
                self._pending[0].key == item.pair.key:
            self._pending = None  # never transitioned: the state is still at that pair
        elif item is not None:
            self.src.after_undo(self.store, item.pair, label)

    def new_item(self, taken: set, wait: bool = True, need: int = 0) -> Item | None:
        if self._pending is not None:
            pair, label = self._pending
            self.fitting = True
            t0 = time.perf_counter()
            try:
                self.src.after_answer(self.store, pair, label)
            finally:
                self.fitting = False
            self.cycle_s.append(time.perf_counter() - t0)
            self._pending = None
        p = self.src.current(self.store)
        if p is None:
            return None
        it = self._item(p)
        return None if it.pair.key in taken else it

    def counts(self) -> tuple[int, int]:
        """(answers with a preference, target) of the live session, as the prompt counts."""
        given, _ = self.src._counts(self.store)
        return given, self.target

    def finished(self) -> bool:
        given, _ = self.src._counts(self.store)
        if given >= self.target:  # -n answers with a preference (skips do not count)
            return True
        return self._pending is None and self.src.current(self.store) is None

    def upcoming(self, taken: set, k: int) -> list[Item]:
        return [Item(f"p{p.pair_index}", p) for p in self.src.upcoming(self.store, k)]

    def answers_changed(self, labels: Labels) -> int:
        return 0

    def status(self) -> dict:
        return {"refitting": bool(self.fitting or self._pending is not None)}

    def close(self) -> None:
        self.src.close()


# ---- the hub -----------------------------------------------------------------------------------

class Hub:
    def __init__(self, store: LabelStore, picker, per_pair: int = 1, first_row: int = 0,
                 gold: Labels | None = None, gold_rate: float = 0.0, seed: int = 0,
                 clock=time.time, hold_s: float = 900.0):
        """``hold_s``: a pair handed out and not answered for this long goes back to the
        others (its annotator left); their late answer is then a 409."""
        if per_pair < 1:
            raise OprlError(f"--per-pair must be at least 1, got {per_pair}")
        if not 0.0 <= gold_rate < 1.0:
            raise OprlError(f"--gold-rate must be in [0, 1), got {gold_rate}")
        if gold_rate > 0 and (gold is None or len(gold) == 0):
            raise OprlError("--gold-rate needs --gold LABELS (a labels file with the answers)")
        self.store = store
        self.picker = picker
        self.K = int(per_pair)
        self.first_row = int(first_row)
        self.seed = int(seed)
        self.clock = clock
        self.hold_s = float(hold_s)
        self.lock = threading.RLock()
        self.assigned: dict[str, Item] = {}
        self.shown_at: dict[str, float] = {}
        self.gold_rate = float(gold_rate)
        self.gold_items: list[Item] = []
        if gold is not None:
            for i in range(len(gold)):
                if int(gold.label[i]) in (0, 1, 2):
                    p = Pair(int(gold.start_a[i]), int(gold.start_b[i]), int(gold.length[i]),
                             int(gold.pair_index[i]) if gold.pool_sha256 == store.labels.pool_sha256
                             else -1)
                    self.gold_items.append(Item(f"g{i}", p, int(gold.label[i])))
        self._gold_keys = {it.pair.key for it in self.gold_items}
        self._requests: dict[str, int] = {}
        self._need: dict[str, int] = {}  # annotator -> picker version with their last answer
        self.answers_now = 0
        self._cache_writes = -1
        self._by_key: dict = {}

    # ---- what the file says -------------------------------------------------------------------
    def _index(self):
        """key -> {annotator: row} for the session's rows (cached per write)."""
        if self._cache_writes != self.store.writes:
            lab = self.store.labels
            by_key: dict = {}
            for i in range(len(lab)):
                by_key.setdefault(row_key(lab, i), {})[lab.annotator[i]] = i
            self._by_key = by_key
            self._cache_writes = self.store.writes
        return self._by_key

    def _inflight(self, key, but: str | None = None) -> int:
        return sum(1 for a, it in self.assigned.items() if it.pair.key == key and a != but)

    def _answered_by(self, key) -> dict:
        return self._index().get(key, {})

    def _complete(self, key) -> bool:
        return len(self._answered_by(key)) >= self.K

    def _session_pairs(self) -> list[Item]:
        return [it for it in self.picker.known() if it.pair.key not in self._gold_keys]

    # ---- handing out ----------------------------------------------------------------------------
    def item(self, item_id: str) -> Item | None:
        with self.lock:
            for it in self.assigned.values():
                if it.id == item_id:
                    return it
            for it in self.picker.known():
                if it.id == item_id:
                    return it
            for it in self.gold_items:
                if it.id == item_id:
                    return it
        return None

    def _gold_turn(self, annotator: str) -> bool:
        if not self.gold_items or self.gold_rate <= 0:
            return False
        k = self._requests.get(annotator, 0)
        u = np.random.default_rng(np.random.SeedSequence(
            [self.seed & 0xFFFFFFFF, _stable(annotator), k, 0x601D])).random()
        return bool(u < self.gold_rate)

    def current(self, annotator: str, wait: bool = True) -> Item | None:
        """The annotator's pair: the one they have, else a new one; None when there is none
        for them now (everything is answered or being answered by others)."""
        with self.lock:
            it = self.assigned.get(annotator)
            if it is not None:
                return it
            if self.done:
                return None
            it = self._choose(annotator, wait)
            if it is not None:
                self.assigned[annotator] = it
                self.shown_at[annotator] = self.clock()
                self._requests[annotator] = self._requests.get(annotator, 0) + 1
            return it

    def _choose(self, annotator: str, wait: bool) -> Item | None:
        now = self.clock()
        for a, t in list(self.shown_at.items()):  # pairs of annotators who left go back
            if a != annotator and now - t > self.hold_s:
                self.assigned.pop(a, None)
                self.shown_at.pop(a, None)
        if self._gold_turn(annotator):
            for it in self.gold_items:
                if annotator not in self._answered_by(it.pair.key):
                    return it
        for it in self._session_pairs():  # open pairs first (K > 1, or an undone answer)
            k = it.pair.key
            got = self._answered_by(k)
            if annotator in got or len(got) + self._inflight(k) >= self.K:
                continue
            return it
        if not hasattr(self.picker, "finished") and \
                len(self._session_pairs()) >= self.picker.target:
            return None
        taken = set(self._index()) | {it.pair.key for it in self.assigned.values()}
        # release the hub's lock while a ranking is awaited (answers keep being saved)
        self.lock.release()
        try:
            it = self.picker.new_item(taken, wait=wait, need=self._need.get(annotator, 0))
        finally:
            self.lock.acquire()
        if annotator in self.assigned:  # a second request of theirs got one meanwhile
            return self.assigned[annotator]  # (the new pair stays known: an open pair)
        if it is not None and (it.pair.key in self._index() or self._inflight(it.pair.key)):
            return None  # taken meanwhile (only when two asked at once); asked again later
        return it

    def upcoming(self, k: int = 2) -> list[Item]:
        with self.lock:
            taken = set(self._index()) | {it.pair.key for it in self.assigned.values()}
        return self.picker.upcoming(taken, k)

    # ---- answers ------------------------------------------------------------------------------
    def answer(self, annotator: str, item_id: str, label: int, watch_s: float | None = None,
               teacher: str | None = None) -> dict:
        """Save ``annotator``'s ``label`` for ``item_id`` (on disk when this returns)."""
        if label not in LABEL_TEXT:
            raise HubError(f"unknown label {label!r}; use A, B, equal or skip")
        with self.lock:
            it = self.item(item_id)
            if it is None:
                raise HubError(f"unknown pair '{item_id}'", 404)
            if annotator in self._answered_by(it.pair.key):
                raise HubError(f"pair '{item_id}' is answered already by {annotator}; undo "
                               "first to change the answer", 409)
            cur = self.assigned.get(annotator)
            if cur is None or cur.id != item_id:
                raise HubError(f"pair '{item_id}' is not {annotator}'s current pair"
                               + (f" ('{cur.id}')" if cur else ""), 409)
            now = self.clock()
            if watch_s is None or not math.isfinite(watch_s):
                watch_s = now - self.shown_at.get(annotator, now)
            self.store.add(it.pair, int(label), teacher or f"human:{annotator}", now,
                           annotator=annotator, watch_s=float(watch_s), gold=it.gold)
            del self.assigned[annotator]
            self.shown_at.pop(annotator, None)
            self.answers_now += 1
            if hasattr(self.picker, "on_answer"):
                self.picker.on_answer(it, int(label))
            row = len(self.store.labels) - 1
            labels = self.store.labels
            self._need[annotator] = self.picker.answers_changed(labels)
        return {"row": row, "pair": item_id, "label": int(label), "text": LABEL_TEXT[int(label)]}

    def session_rows(self, annotator: str) -> list[int]:
        lab = self.store.labels
        keys = {it.pair.key for it in self.picker.known()} | self._gold_keys
        return [i for i in range(self.first_row, len(lab))
                if lab.annotator[i] == annotator and row_key(lab, i) in keys]

    def undo(self, annotator: str) -> dict:
        with self.lock:
            rows = self.session_rows(annotator)
            if not rows:
                raise HubError("nothing to undo", 409)
            i = rows[-1]
            lab = self.store.labels
            key = row_key(lab, i)
            label = int(lab.label[i])
            it = next((x for x in list(self.picker.known()) + self.gold_items
                       if x.pair.key == key), None)
            self.store.remove(i)
            if hasattr(self.picker, "on_undo"):
                cur = self.assigned.get(annotator)
                if cur is not None and cur is not it and hasattr(self.picker, "_items"):
                    # the pair on screen goes back unasked (the sequence returns to `it`)
                    self.picker._items.pop(cur.pair.pair_index, None)
                self.picker.on_undo(it, label)
            if it is not None:
                self.assigned[annotator] = it  # asked again (the pair they had goes back)
                self.shown_at[annotator] = self.clock()
            self.answers_now = max(0, self.answers_now - 1)
            labels = self.store.labels
            self._need[annotator] = self.picker.answers_changed(labels)
        return {"pair": it.id if it else None, "label": label, "text": LABEL_TEXT[label]}

    def release(self, annotator: str) -> None:
        """Give the annotator's current pair back (they left)."""
        with self.lock:
            self.assigned.pop(annotator, None)

    # ---- progress -----------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        with self.lock:
            if hasattr(self.picker, "finished"):
                return self.picker.finished() and not self.assigned
            items = self._session_pairs()
            if getattr(self.picker, "exhausted", False) and len(items) < self.picker.target:
                return all(self._complete(it.pair.key) for it in items)  # the pool ran out
            if len(items) < self.picker.target:
                return False
            return all(self._complete(it.pair.key) for it in items[:self.picker.target])

    def progress(self, annotator: str | None = None) -> dict:
        with self.lock:
            if hasattr(self.picker, "counts"):
                got, target = self.picker.counts()
            else:
                target = self.picker.target * self.K
                got = sum(min(self.K, len(self._answered_by(it.pair.key)))
                          for it in self._session_pairs())
            lab = self.store.labels
            mine = len(self.session_rows(annotator)) if annotator else 0
            return {"done": int(got), "total": int(target), "mine": int(mine),
                    "labels": len(lab), "annotators_active": len(self.assigned),
                    "skipped": int((lab.label[self.first_row:] == LABEL_SKIP).sum())}

    def close(self) -> None:
        self.picker.close()
