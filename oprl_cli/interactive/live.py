"""Live active learning: refit after every answer, ask the pair the refitted model picks.

The sequence is a pure function of the starting model, the labels and the seed
(:meth:`LiveLearner.transition`): after answer ``k`` (on pool pair ``p_k``) the model is
``fit_reward(dataset, all labels so far, epochs=1, seed=seed_k, init=previous model)`` (no refit
for a skip) and the next pair is ``select_queries(model, dataset, pool, acq, 1, exclude=every
pair asked so far, seed=seed'_k)``. :meth:`LiveLearner.replay` computes it sequentially; it is
the reference the live session must equal.

The live session uses the person's watching time (:class:`Speculator`): while pair ``k`` is on
screen, one background thread computes the transition for each possible answer, most likely
first (the model's own P(A better) orders A and B; then skip, then equal), so when the answer
comes its successor is usually ready. The one whose answer was given is kept, the others are
dropped; undo returns to the previous state (its results are still cached). Rendering of the
candidates' pairs runs ahead through a callback.

A live session is resumable: ``<labels>.live.json`` beside the labels file records the pool,
model, acquisition and seed and the row where the session's answers start; re-running replays
those answers (refits only) to rebuild exactly the model the session had.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from oprl_cli import api
from oprl_cli.errors import FormatError, OprlError
from oprl_cli.formats.labels import (LABEL_A, LABEL_B, LABEL_EQUAL, LABEL_SKIP, Labels,
                                     concat_labels, take_labels)
from oprl_cli.interactive.session import LabelStore, Pair, Progress, sidecar_path
from oprl_cli.render.compose import write_bytes
from oprl_cli.reward.fit import snippet_returns
from oprl_cli.reward.loop import scorer_for
from oprl_cli.reward.pool import labelled_pairs
from oprl_cli.reward.select import check_model_for, parse_acquisition

BRANCH_ORDER_TAIL = (LABEL_SKIP, LABEL_EQUAL)


def step_seed(seed: int, step: int, salt: int) -> int:
    return int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(step), salt])
               .generate_state(1)[0])


def labels_slice(lab: Labels, sl) -> Labels:
    return take_labels(lab, sl)


@dataclass(eq=False)
class LiveState:
    """The model and what has been asked after ``step`` answers of the live session."""

    model: object
    labels: Labels  # every label the refits use (file rows)
    asked: np.ndarray  # (P,) bool: pool pairs never to ask again
    step: int
    pair: int | None  # pool pair to ask now; None when the pool is exhausted
    score: float = float("nan")
    parent: "LiveState | None" = None
    branches: dict = field(default_factory=dict)  # label -> _Task
    note: str = ""
    ordered: bool = False  # its branches are queued most likely first


class LiveLearner:
    """The deterministic refit-and-pick step of live active learning."""

    def __init__(self, ds, pool, acq: str, model0, seed: int = 0, epochs: int = 1,
                 beta: float | None = None, dataset_ref: str | None = None,
                 dataset_sha256: str | None = None):
        kind, _ = parse_acquisition(acq)
        # without a model, oprl_cli.reward.loop.scorer_for's rule applies: fit one from the
        # labels once they hold a usable answer, until then ask random pairs
        self.needs_model = kind is not None
        check_model_for(acq, model0)
        self.ds, self.pool, self.acq, self.model0 = ds, pool, acq, model0
        self.seed, self.epochs, self.beta = int(seed), int(epochs), beta
        self.fit_cfg = None if model0 is None else dataclasses.replace(model0.config,
                                                                       epochs=int(epochs))
        self.dataset_ref = dataset_ref or pool.dataset
        self.dataset_sha256 = dataset_sha256 or pool.dataset_sha256
        self.refits = 0
        self.picks = 0
        self.timings: list[tuple[float, float]] = []  # (refit s, pick s) per transition

    # ---- the pure steps ----------------------------------------------------------------------
    def pair(self, idx: int) -> Pair:
        sa, sb, ln = self.pool.pair_rows(np.array([idx]))
        return Pair(int(sa[0]), int(sb[0]), int(ln[0]), int(idx))

    def pick(self, model, asked: np.ndarray, step: int) -> tuple[int | None, float, str]:
        if asked.all():
            return None, float("nan"), "every candidate pair of the pool has been asked"
        # no model yet: api.choose_queries applies scorer_for's rule (a random pick)
        c = api.choose_queries(self.pool, self.acq, 1, model=model, exclude=asked,
                               dataset=self.ds, seed=step_seed(self.seed, step, 2),
                               beta=self.beta, write=False)
        r = c.search
        self.picks += 1
        return int(r.idx[0]), float(r.scores[0]), "; ".join(r.notes)

    def pick_many(self, model, asked: np.ndarray, step: int, n: int) -> list[int]:
        """The best ``n`` free pairs, best first (the crowd's look-ahead ranking)."""
        free = int((~asked).sum())
        if free == 0:
            return []
        c = api.choose_queries(self.pool, self.acq, min(int(n), free), model=model,
                               exclude=asked, dataset=self.ds,
                               seed=step_seed(self.seed, step, 2), beta=self.beta, write=False)
        self.picks += 1
        return [int(i) for i in c.search.idx]

    def refit(self, model, labels: Labels, step: int):
        if model is None:
            return self.start_model(labels, step)

        cfg = self.fit_cfg or dataclasses.replace(model.config, epochs=self.epochs)
        m = api.fit_reward(labels, dataset=self.ds, config=cfg, init=model,
                           seed=step_seed(self.seed, step, 1), write=False).model
        self.refits += 1
        return m

    def start_model(self, labels: Labels, step: int = 0):
        """The model before any warm-started refit: ``model0``, else (an acquisition that needs
        a model) one fitted from scratch from ``labels`` by the rule of
        :func:`oprl_cli.reward.loop.scorer_for`, else None (random picks)."""
        if self.model0 is not None:
            return self.model0
        if not self.needs_model:
            return None

        sc = scorer_for(self.acq, self.ds, labels=labels, seed=step_seed(self.seed, step, 1))
        if sc.model is not None:
            self.refits += 1
        return sc.model

    def row(self, idx: int, label: int, teacher: str = "", when: float = 0.0) -> Labels:
        p = self.pair(idx)
        return Labels(self.dataset_ref, self.dataset_sha256, self.pool.sha256 or None,
                      [p.start_a], [p.start_b], [p.length], [idx], [int(label)], [teacher],
                      [when])

    def asked_of(self, labels: Labels) -> np.ndarray:
        return labelled_pairs(self.pool, labels)

    def initial(self, labels: Labels) -> LiveState:
        """The state before the session's first answer: ``model0``, pairs in ``labels`` asked."""
        asked = self.asked_of(labels)
        model = self.start_model(labels)
        pair, score, note = self.pick(model, asked, 0)
        return LiveState(model, labels, asked, 0, pair, score, note=note)

    def transition(self, state: LiveState, label: int, cancelled=None) -> LiveState:
        """The state after answering ``label`` on ``state.pair`` (pure: ``state`` unchanged)."""
        if state.pair is None:
            raise OprlError("no pair to answer: the pool is exhausted")

        t0 = time.perf_counter()
        labels = concat_labels(state.labels, self.row(state.pair, label))
        asked = state.asked.copy()
        asked[state.pair] = True
        step = state.step + 1
        model = state.model if label == LABEL_SKIP else self.refit(state.model, labels, step)
        if cancelled is not None and cancelled():
            return None
        t1 = time.perf_counter()
        pick_model = model if cancelled is None or model is None else \
            CancellableModel(model, cancelled)
        try:
            pair, score, note = self.pick(pick_model, asked, step)
        except Cancelled:
            return None
        self.timings.append((t1 - t0, time.perf_counter() - t1))
        return LiveState(model, labels, asked, step, pair, score, note=note)

    def replay(self, base: Labels, answers: Labels, pick: bool = True) -> LiveState:
        """The state after the session's ``answers`` (file rows, in order), computed
        sequentially from ``model0`` on ``base`` (the labels before the session). Only the last
        pick is made (earlier picks do not influence the model)."""
        state = LiveState(self.start_model(base), base, self.asked_of(base), 0, None)
        for i in range(len(answers)):
            idx = int(answers.pair_index[i])
            one = labels_slice(answers, slice(i, i + 1))
            if idx < 0 or self.pool.sha256 and answers.pool_sha256 not in (None,
                                                                          self.pool.sha256):
                hit = np.flatnonzero(self.asked_of(one))
                if hit.size == 0:
                    raise FormatError(answers.source or None, f"row {i} of the live session is "
                                      "not a pair of the pool", "use the pool the session "
                                      "was started with")
                idx = int(hit[0])
            labels = concat_labels(state.labels, one)
            asked = state.asked.copy()
            asked[idx] = True
            step = state.step + 1
            lab = int(answers.label[i])
            model = state.model if lab == LABEL_SKIP else self.refit(state.model, labels, step)
            state = LiveState(model, labels, asked, step, idx, parent=state)
        if pick:
            state.pair, state.score, state.note = self.pick(state.model, state.asked, state.step)
        return state

    def reference_picks(self, base: Labels, answers: Labels) -> list[int | None]:
        """Sequential recomputation in one pass: the pair the model picks before the session's
        first answer and after each of ``answers`` (refit + pick at every step, no threads).
        Entry ``j`` is what answer ``j`` should have been asked about."""
        state = self.initial(base)
        picks = [state.pair]
        for i in range(len(answers)):
            state.pair = int(answers.pair_index[i])  # follow the answers actually given
            state = self.transition(state, int(answers.label[i]))
            picks.append(state.pair)
        return picks

    def p_a(self, state: LiveState) -> float:
        """The model's probability that A is better on the state's pair (orders the branches)."""
        if state.model is None or state.pair is None:
            return 0.5

        p = self.pair(state.pair)
        try:
            r = snippet_returns(state.model, self.ds, [p.start_a, p.start_b], p.length)
            r = np.asarray(r, np.float64).reshape(-1, 2)
            d = r[:, 0] - r[:, 1]
        except Exception:  # noqa: BLE001 - ordering is an optimisation only
            return 0.5
        return float(np.mean(1.0 / (1.0 + np.exp(-np.clip(d, -50, 50)))))

    def branch_order(self, state: LiveState) -> list[int]:
        first = [LABEL_A, LABEL_B] if self.p_a(state) >= 0.5 else [LABEL_B, LABEL_A]
        return first + list(BRANCH_ORDER_TAIL)


# ---- speculation -------------------------------------------------------------------------------

class Cancelled(Exception):
    """A speculative transition was stopped because its answer was not the one given."""


class CancellableModel:
    """A reward model whose ``state_rewards`` checks ``cancelled()`` between pieces.

    The pieces are whole multiples of the model's own chunk (4 x 2048 rows), so every row goes
    through exactly the same computation as in one call: results are bit-identical."""

    def __init__(self, model, cancelled):
        self._model = model
        self._cancelled = cancelled

    def __getattr__(self, name):
        return getattr(self._model, name)

    def state_rewards(self, obs, acts=None, seed: int = 0, **kw):
        # the model's own chunk for this device (kw may name one)
        piece = 4 * self._model._plan(kw.get("chunk"), kw.get("backend"), "float32")[0]
        T = obs.shape[0]
        if T <= piece:
            if self._cancelled():
                raise Cancelled()
            return self._model.state_rewards(obs, acts, seed=seed, **kw)
        out = []
        for s in range(0, T, piece):
            if self._cancelled():
                raise Cancelled()
            out.append(self._model.state_rewards(obs[s:s + piece], None if acts is None else
                                                 acts[s:s + piece], seed=seed, **kw))
        return np.concatenate(out, axis=1)


class _Task:
    __slots__ = ("state", "label", "status", "result", "error", "done", "cancel")

    def __init__(self, state, label):
        self.state, self.label = state, label
        self.cancel = False
        self.status = "queued"  # queued | running | done
        self.result = None
        self.error = None
        self.done = threading.Event()


class Speculator:
    """One background thread computing the successors of the state on screen, best guess first.

    ``get(state, label)`` returns the successor for the answer given: at once when computed,
    after waiting when running, or computed first when still queued. Tasks of states no longer
    on screen are dropped before they start. ``on_ready(state)`` is called (in the worker) for
    every computed successor, e.g. to render its pair ahead.
    """

    def __init__(self, learner: LiveLearner, on_ready=None, enabled: bool = True):
        self.learner = learner
        self.on_ready = on_ready
        self.enabled = enabled
        self._cv = threading.Condition()
        self._queue: list[_Task] = []
        self._active: LiveState | None = None
        self._stop = False
        self._thread = None
        self._running: _Task | None = None
        self.waits: list[float] = []  # seconds get() waited, per answer
        self.hits = 0
        self.cancelled = 0  # speculative transitions stopped early

    def _ensure_thread(self):
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="oprl-speculate", daemon=True)
            self._thread.start()

    def speculate(self, state: LiveState, order: list[int] | None = None) -> None:
        """Make ``state`` the one on screen and queue its successors (the worker puts the
        model's more likely answer first; nothing heavy runs in the caller's thread)."""
        with self._cv:
            self._active = state
            self._queue = [t for t in self._queue if t.state is state]
            r = self._running
            if r is not None and r.state is not state:
                r.cancel = True  # its state is no longer on screen
            if not self.enabled or state.pair is None:
                return
            if order is not None:
                state.ordered = True
            order = order or [LABEL_A, LABEL_B, *BRANCH_ORDER_TAIL]
            for lab in order:
                t = state.branches.get(lab)
                if t is not None and t.status == "done" and isinstance(t.error, Cancelled):
                    t = None
                if t is None or (t.status == "queued" and t not in self._queue):
                    t = t or _Task(state, lab)
                    state.branches[lab] = t
                    self._queue.append(t)
            self._cv.notify_all()
        self._ensure_thread()

    def get(self, state: LiveState, label: int) -> LiveState:
        t0 = time.perf_counter()
        first = True
        while True:
            with self._cv:
                t = state.branches.get(label)
                if t is not None and t.status == "done" and isinstance(t.error, Cancelled):
                    t = None
                if first and t is not None and t.status == "done":
                    self.hits += 1
                first = False
                r = self._running
                if r is not None and r is not t:
                    r.cancel = True  # the answer is known: other successors are not needed
                if t is None or (t.status == "queued" and t not in self._queue):
                    t = _Task(state, label)
                    state.branches[label] = t
                if t.status == "queued":
                    if t in self._queue:
                        self._queue.remove(t)
                    self._queue.insert(0, t)
                    state.ordered = True  # no reordering: this one is needed now
                    self._active = state
                    self._cv.notify_all()
            self._ensure_thread()
            t.done.wait()
            if not isinstance(t.error, Cancelled) or self._stop:
                break
        self.waits.append(time.perf_counter() - t0)
        if t.error is not None:
            raise t.error
        return t.result

    def _run(self):
        while True:
            with self._cv:
                while not self._stop and not self._queue:
                    self._cv.wait()
                if self._stop:
                    return
                t = self._queue[0]
                if t.state is not self._active:
                    self._queue.pop(0)
                    continue  # stale: the state is no longer on screen
                need_order = not t.state.ordered
            if need_order:  # most likely answer first (a small forward pass, off the UI thread)
                order = self.learner.branch_order(t.state)
                with self._cv:
                    if not t.state.ordered:  # (a get() may have asked for one meanwhile)
                        t.state.ordered = True
                        mine = [q for q in self._queue if q.state is t.state]
                        rest = [q for q in self._queue if q.state is not t.state]
                        mine.sort(key=lambda q: order.index(q.label))
                        self._queue = mine + rest
                continue
            with self._cv:
                if not self._queue or self._queue[0] is not t:
                    continue
                self._queue.pop(0)
                t.status = "running"
                self._running = t
            try:
                t.result = self.learner.transition(t.state, t.label,
                                                   cancelled=lambda: self._stop or t.cancel)
                if t.result is None:
                    t.error = Cancelled()
            except BaseException as e:  # noqa: BLE001 - delivered to whoever waits
                t.error = e
            with self._cv:
                self._running = None
                if isinstance(t.error, Cancelled):
                    self.cancelled += 1
                t.status = "done"
                t.done.set()
            if t.error is None and self.on_ready is not None and t.result.pair is not None:
                try:
                    self.on_ready(t.result)
                except Exception:  # noqa: BLE001 - prefetching is best effort
                    pass

    def close(self, timeout: float = 60.0):
        """Stop the worker; waits for a running transition (torch must not be running in a
        thread while the interpreter shuts down)."""
        with self._cv:
            self._stop = True
            self._queue = []
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)


# ---- the pair source for a Session --------------------------------------------------------------

class ActiveSource:
    """Live active learning as a :class:`~oprl_cli.interactive.session.Session` pair source."""

    def __init__(self, learner: LiveLearner, speculator: Speculator, n: int, first_row: int,
                 state: LiveState):
        self.learner = learner
        self.spec = speculator
        self.n = int(n)
        self.first_row = int(first_row)
        self.state = state
        self.shown: list[int] = []  # pool pairs in the order they were asked (this run)
        self.spec.speculate(state)

    def _rows(self, store: LabelStore):
        return list(range(self.first_row, len(store.labels)))

    def _counts(self, store):
        lab = store.labels.label[self.first_row:]
        skipped = int((lab == LABEL_SKIP).sum())
        return int(lab.shape[0]) - skipped, skipped

    def current(self, store):
        given, _ = self._counts(store)
        if given >= self.n or self.state.pair is None:
            return None
        p = self.learner.pair(self.state.pair)
        p = Pair(p.start_a, p.start_b, p.length, p.pair_index, self.state.score)
        if not self.shown or self.shown[-1] != p.pair_index:
            self.shown.append(p.pair_index)
        return p

    def upcoming(self, store, k):
        out = []
        for t in list(self.state.branches.values()):
            if t.status == "done" and t.error is None and t.result.pair is not None:
                out.append(self.learner.pair(t.result.pair))
        return out[:k]

    def session_rows(self, store):
        return self._rows(store)

    def progress(self, store):
        given, skipped = self._counts(store)
        return Progress(given, self.n, given, skipped, min(given + 1, self.n))

    def after_answer(self, store, pair, label):
        prev = self.state
        nxt = self.spec.get(prev, int(label))
        nxt.parent = prev
        # the successors of other answers are not needed any more (undo recomputes them)
        prev.branches = {int(label): prev.branches[int(label)]}
        self.state = nxt
        self.spec.speculate(nxt)

    def after_undo(self, store, pair, label):
        if self.state.parent is not None:
            self.state = self.state.parent
        else:  # undoing an answer of an earlier run: rebuild by replay
            base = labels_slice(store.labels, slice(0, self.first_row))
            rest = labels_slice(store.labels, slice(self.first_row, None))
            self.state = self.learner.replay(base, rest)
        self.spec.speculate(self.state)

    def close(self):
        self.spec.close()


# ---- resumable sessions -------------------------------------------------------------------------

def session_settings(pool, model_path: str | None, model_sha: str | None, acq: str, seed: int,
                     epochs: int) -> dict:
    return {"version": 1, "pool": str(pool.source), "pool_sha256": pool.sha256,
            "model": model_path, "model_sha256": model_sha, "acq": acq, "seed": int(seed),
            "epochs": int(epochs)}


def open_live_session(store: LabelStore, settings: dict) -> tuple[int, bool]:
    """``(first_row, resumed)`` of the live session in ``store``'s file; writes the sidecar for a
    new session. A sidecar with other settings and answers after its first row is an error."""
    side = sidecar_path(store.path)
    old = None
    if side.exists() and store.path.exists():
        try:
            old = json.loads(side.read_text())
        except (OSError, ValueError):
            old = None
    if old is not None:
        first = int(old.get("first_row", -1))
        same = all(old.get(k) == settings.get(k) for k in
                   ("pool_sha256", "model_sha256", "acq", "seed", "epochs"))
        if 0 <= first <= len(store.labels):
            if same:
                return first, first < len(store.labels)
            if first < len(store.labels):
                diff = [k for k in ("pool_sha256", "model_sha256", "acq", "seed", "epochs")
                        if old.get(k) != settings.get(k)]
                raise OprlError(f"{store.path}: holds a live session started with other "
                                f"settings ({', '.join(diff)} differ; see {side.name}); resume "
                                "it with the same --active/--model/--acq/--seed, or write to "
                                "another -o")
    first = len(store.labels)
    rec = dict(settings, first_row=first)
    write_bytes(side, (json.dumps(rec, indent=1, sort_keys=True) + "\n").encode())
    return first, False
