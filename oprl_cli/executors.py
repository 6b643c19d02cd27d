"""Where a sweep's independent trainings run: in this process, a local process pool, or Ray.

A sweep (``oprl degradation``, the experiment scripts) hands an executor a picklable function
and a list of jobs; :meth:`Executor.map` yields each job's result as soon as it finishes, in
completion order, so the caller can write it at once. Jobs are expected to be idempotent and to
keep their own results and checkpoints (as degradation's jobs do in the work folder): a job
that is run again after a lost worker resumes rather than restarts.

* ``local`` (default): ``workers`` spawned processes (one torch thread each), or this process
  when ``workers`` is 1 -- oprl's behaviour before executors existed.
* ``ray``: each job is a Ray task (``pip install 'oprl[ray]'``), on a local Ray started here
  (``workers`` CPUs) or on an existing cluster (``ray_address``, e.g. ``auto`` or
  ``ray://head:10001``). A task whose worker dies is retried (``max_retries``); every other
  task goes on. On a cluster of several machines the dataset and the work folder must be at
  the same path on every node (a shared file system).

Progress: a job may call :func:`report` (key, done, total, metrics); the local executor
forwards the calls to the ``progress`` callback (through a queue from its workers); Ray reports
only finished jobs.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue as queue_mod
import socket
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Callable, Iterable, Iterator

from oprl_cli.errors import OprlError
from oprl_cli.runtime import set_threads

EXECUTORS = ("local", "ray")

_SINK = None  # where report() goes in this process: a queue (.put_nowait) or None


def report(*item) -> None:
    """A job's progress (key, done, total, metrics); best effort, never raises."""
    if _SINK is not None:
        try:
            _SINK.put_nowait(item)
        except Exception:  # noqa: BLE001 - progress is best effort
            pass


def _init_worker(q, threads: int) -> None:
    global _SINK
    _SINK = q
    os.environ["OMP_NUM_THREADS"] = str(threads)
    set_threads(threads)


class _Direct:
    def __init__(self, progress):
        self.progress = progress

    def put_nowait(self, item):
        if self.progress is not None:
            self.progress(*item)


def _drain(q, progress) -> None:
    while True:
        try:
            item = q.get_nowait()
        except (queue_mod.Empty, EOFError, OSError):
            return
        if progress is not None:
            progress(*item)


class Executor:
    name = "?"

    def map(self, fn: Callable, jobs: Iterable, progress: Callable | None = None,
            inline_fn: Callable | None = None) -> Iterator:
        """Yield ``fn(job)`` for every job as each finishes. ``inline_fn`` (if given) is used
        instead of ``fn`` when a job runs in this very process."""
        raise NotImplementedError

    def describe(self) -> str:
        return self.name


class LocalExecutor(Executor):
    """This process (``workers == 1``) or a pool of spawned worker processes."""

    name = "local"

    def __init__(self, workers: int = 1, threads: int = 1):
        if workers <= 0:
            raise OprlError(f"--workers must be positive, got {workers}")
        self.workers = workers
        self.threads = threads

    def describe(self) -> str:
        return f"{self.workers} local worker{'s' if self.workers != 1 else ''}"

    def map(self, fn, jobs, progress=None, inline_fn=None):
        global _SINK
        jobs = list(jobs)
        if self.workers == 1:
            old = _SINK
            _SINK = _Direct(progress)
            try:
                for j in jobs:
                    yield (inline_fn or fn)(j)
            finally:
                _SINK = old
            return
        ctx = mp.get_context("spawn")
        with ctx.Manager() as mgr:
            q = mgr.Queue()
            with ProcessPoolExecutor(max_workers=min(self.workers, len(jobs)), mp_context=ctx,
                                     initializer=_init_worker, initargs=(q, self.threads)) as ex:
                pending = {ex.submit(fn, j) for j in jobs}
                while pending:
                    done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                    _drain(q, progress)
                    for f in done:
                        yield f.result()  # re-raises a worker's OprlError
                _drain(q, progress)


def _import_ray():
    try:
        import ray
    except ImportError:
        raise OprlError("--executor ray needs Ray: pip install 'oprl[ray]'") from None
    return ray


def _probe(address: str, timeout: float = 5.0) -> None:
    """Fail fast when nothing listens at ``host:port`` (Ray itself would retry for minutes)."""
    hostport = address.split("://", 1)[-1].rsplit("/", 1)[0]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        return  # let Ray interpret it
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as e:
        raise OprlError(f"--ray-address {address}: nothing answers there ({e.strerror or e}); "
                        "start a cluster with `ray start --head` or check the address") from None


def _ray_task(fn, job, threads):
    """Body of every Ray task: one torch thread, then the job."""
    os.environ["OMP_NUM_THREADS"] = str(threads)
    set_threads(threads)
    return fn(job)


class RayExecutor(Executor):
    """Each job a Ray task, retried when its worker dies."""

    name = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None,
                 max_retries: int = 3, threads: int = 1):
        self.address = address
        self.workers = workers
        self.max_retries = max_retries
        self.threads = threads

    def describe(self) -> str:
        return f"ray ({self.address or 'local'})"

    def _init(self):
        ray = _import_ray()
        if ray.is_initialized():
            return ray, False
        kw = {"ignore_reinit_error": True, "log_to_driver": False,
              "include_dashboard": False, "configure_logging": False}
        # the workers must import oprl_cli as this process does (an editable or cwd checkout)
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        kw["runtime_env"] = {"env_vars": {"PYTHONPATH": os.pathsep.join(
            p for p in (root, os.environ.get("PYTHONPATH")) if p), "OMP_NUM_THREADS": "1"}}
        if self.address and self.address != "auto":
            _probe(self.address)
        try:
            if self.address:
                ray.init(address=self.address, **{k: v for k, v in kw.items()
                                                  if k != "include_dashboard"})
            else:
                ray.init(num_cpus=self.workers or os.cpu_count() or 1, **kw)
        except Exception as e:  # noqa: BLE001 - e.g. no cluster at the address
            raise OprlError(f"cannot start or reach Ray"
                            f"{' at ' + self.address if self.address else ''} ({e}); check "
                            "--ray-address (or start a cluster with `ray start --head`)") from None
        return ray, True

    def map(self, fn, jobs, progress=None, inline_fn=None):
        ray, started = self._init()
        try:
            task = ray.remote(num_cpus=1, max_retries=self.max_retries)(_ray_task)
            refs = [task.remote(fn, j, self.threads) for j in jobs]
            pending = list(refs)
            while pending:
                done, pending = ray.wait(pending, num_returns=1, timeout=1.0)
                for r in done:
                    try:
                        yield ray.get(r)
                    except ray.exceptions.RayTaskError as e:
                        cause = e.as_instanceof_cause() if hasattr(e, "as_instanceof_cause") \
                            else e
                        if isinstance(cause, OprlError) or isinstance(
                                getattr(e, "cause", None), OprlError):
                            raise getattr(e, "cause", None) or cause from None
                        raise
        finally:
            if started:
                ray.shutdown()


def make_executor(name: str = "local", *, workers: int = 1, ray_address: str | None = None,
                  max_retries: int = 3) -> Executor:
    """The executor called ``name`` (``local`` or ``ray``)."""
    if name == "local":
        if ray_address:
            raise OprlError("--ray-address needs --executor ray")
        return LocalExecutor(workers)
    if name == "ray":
        return RayExecutor(ray_address, workers, max_retries)
    raise OprlError(f"--executor {name}: unknown; use local or ray")
