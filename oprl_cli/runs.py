"""Runs you can watch: TensorBoard scalars of a command's run (``--tensorboard DIR``).

Every writing command that trains (fit-reward, learn-reward, train-policy, degradation) takes
``--tensorboard DIR`` and writes its scalars into ``DIR/<run>``, one run per subfolder, named
after the command's output without its extension (``umaze.policy.h5`` -> ``umaze.policy``; a
degradation sweep: ``umaze.degradation/gt-s0`` ... one run per training, and
``umaze.degradation/table``). ``tensorboard --logdir DIR`` then shows them side by side while
they run. The scalars are fed from the progress callbacks the commands already have, so no
algorithm knows about TensorBoard:

* :class:`TrainingScalars` -- a ``progress(done, total, metrics)`` callback (train-policy, a
  degradation job): ``train/<metric>`` at step = units done, and ``speed/<unit>s_per_s``
  between two reports.
* :class:`SweepScalars` -- a ``progress(key, done, total, metrics)`` callback (degradation):
  one :class:`TrainingScalars` per key, and ``eval/return`` of a finished job.
* :meth:`Scalars.add` -- anything else (fit-reward's loss per epoch, learn-reward's held-out
  accuracy per round).

Events are written by TensorBoard's own event-file writer (``pip install
'oprl[tensorboard]'``), flushed every few seconds while a run goes on and when it ends (also
on Ctrl-C or an error: the writers are context managers). A run that starts afresh replaces the
event files of its folder; one that resumes (train-policy from its checkpoint, a degradation
sweep reusing its work folder) appends to them.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Callable

from oprl_cli.errors import OprlError

INSTALL_HINT = "pip install 'oprl[tensorboard]'"
#: seconds between flushes of a live run
FLUSH_S = 2.0
EVENT_GLOB = "events.out.tfevents.*"


def require() -> None:
    """OprlError (one line, saying what to install) when TensorBoard's writer cannot be
    imported; called when ``--tensorboard`` is parsed, before any work."""
    try:
        from tensorboard.summary.writer.event_file_writer import EventFileWriter  # noqa: F401
    except ImportError:
        raise OprlError(f"--tensorboard needs TensorBoard, which is not installed; "
                        f"{INSTALL_HINT}") from None


def run_name(output: str | Path) -> str:
    """The run's name for an output path: its file name without the extension
    (``umaze.policy.h5`` -> ``umaze.policy``, ``table.json`` -> ``table``); a folder's name
    as it is."""
    p = Path(output)
    return p.stem if p.suffix in (".h5", ".json", ".hdf5") else p.name


class Scalars:
    """One TensorBoard run (a folder of event files): ``add(tag, value, step)``. The folder
    and its event file are made at the first scalar, so that a command that fails before it
    has anything to say leaves nothing behind (and replaces nothing)."""

    def __init__(self, folder: str | Path, fresh: bool = True):
        require()
        # the optional dependency (oprl[tensorboard]): imported only when a run is asked for
        from tensorboard.compat.proto.event_pb2 import Event
        from tensorboard.compat.proto.summary_pb2 import Summary
        from tensorboard.summary.writer.event_file_writer import EventFileWriter

        self._Event, self._Summary, self._EventFileWriter = Event, Summary, EventFileWriter
        self.folder = Path(folder)
        if self.folder.exists() and not self.folder.is_dir():
            raise OprlError(f"{self.folder}: exists and is not a folder; pass another "
                            "--tensorboard DIR")
        self.fresh = fresh
        self._w = None
        self.closed = False

    def _writer(self):
        if self._w is None:
            self.folder.mkdir(parents=True, exist_ok=True)
            if self.fresh:
                for old in self.folder.glob(EVENT_GLOB):
                    old.unlink()
            self._w = self._EventFileWriter(str(self.folder), max_queue_size=100,
                                            flush_secs=FLUSH_S)
        return self._w

    def add(self, tag: str, value: float, step: int) -> None:
        S = self._Summary
        summ = S(value=[S.Value(tag=tag, simple_value=float(value))])
        self._writer().add_event(self._Event(summary=summ, wall_time=time.time(),
                                             step=int(step)))

    def add_all(self, values: dict, step: int, prefix: str = "") -> None:
        """Every finite number of ``values`` as ``prefix + key`` (other values are left
        out: a held-out accuracy without pairs to score is NaN)."""
        for k, v in values.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
                self.add(prefix + k, v, step)

    def flush(self) -> None:
        if self._w is not None:
            self._w.flush()

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            if self._w is not None:
                self._w.close()  # flushes

    def __enter__(self) -> "Scalars":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class NoScalars:
    """What a command holds without ``--tensorboard``: every call does nothing."""

    folder = None

    def add(self, tag, value, step) -> None:
        pass

    def add_all(self, values, step, prefix="") -> None:
        pass

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass

    def __call__(self, *args) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass


def scalars(root: str | Path | None, output: str | Path, fresh: bool = True):
    """The run of ``output`` under ``root`` (``--tensorboard``), or a :class:`NoScalars` when
    ``root`` is None. Use it as a context manager, so that the run is flushed and closed when
    the command ends, however it ends."""
    if root is None:
        return NoScalars()
    return Scalars(Path(root) / run_name(output), fresh=fresh)


class TrainingScalars:
    """A training's ``progress(done, total, metrics)`` into a run: ``train/<metric>`` at step
    ``done`` and ``speed/<unit>s_per_s`` (units per second since the last report)."""

    def __init__(self, run: Scalars | NoScalars, unit: str = "step",
                 clock: Callable[[], float] = time.perf_counter):
        self.run, self.unit, self.clock = run, unit, clock
        self.last: tuple[int, float] | None = None
        self.done = 0

    def __call__(self, done: int, total: int, metrics: dict) -> None:
        now = self.clock()
        if metrics:
            self.run.add_all(metrics, done, "train/")
        if self.last is not None and done > self.last[0] and now > self.last[1]:
            self.run.add(f"speed/{self.unit}s_per_s", (done - self.last[0]) / (now - self.last[1]),
                         done)
        if self.last is None or done != self.last[0]:
            self.last = (done, now)
        self.done = done


class SweepScalars:
    """A sweep's ``progress(key, done, total, metrics)`` (degradation): each key its own run
    ``root/<name>/<key>`` with :class:`TrainingScalars`; a finished job's report (``done ==
    total == 1`` with a ``return``) is ``eval/return`` at the job's last training step (or
    ``length`` for a job reused from an earlier run). Close it (a context manager) to flush
    every run."""

    def __init__(self, root: str | Path | None, output: str | Path, unit: str = "step",
                 length: int = 0):
        self.root = None if root is None else Path(root) / run_name(output)
        self.unit, self.length = unit, length
        self.runs: dict[str, Scalars] = {}
        self.trainings: dict[str, TrainingScalars] = {}
        if self.root is not None:
            require()

    def run(self, key: str) -> Scalars | NoScalars:
        if self.root is None:
            return NoScalars()
        if key not in self.runs:
            # a sweep resumes from its work folder: its runs append
            self.runs[key] = Scalars(self.root / key, fresh=False)
        return self.runs[key]

    def __call__(self, key: str, done: int, total: int, metrics: dict) -> None:
        if self.root is None:
            return
        if key not in self.trainings:
            self.trainings[key] = TrainingScalars(self.run(key), self.unit)
        tr = self.trainings[key]
        if "return" in metrics and done == total == 1:
            step = tr.done or self.length
            self.run(key).add("eval/return", metrics["return"], step)
            self.run(key).flush()
            return
        tr(done, total, metrics)

    def summary(self, values: dict, name: str = "table") -> None:
        """The sweep's results (finite numbers of ``values``) as the run ``<root>/<name>``
        at step ``length``, replacing an earlier run's."""
        if self.root is None:
            return
        if name not in self.runs:
            self.runs[name] = Scalars(self.root / name, fresh=True)
        self.runs[name].add_all(values, self.length)

    def close(self) -> None:
        for r in self.runs.values():
            r.close()

    def __enter__(self) -> "SweepScalars":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
