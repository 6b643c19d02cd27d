"""Process settings, chosen in one place: :func:`configure`.

``oprl``'s ``main()`` calls :func:`configure` before any command runs (and before torch or MuJoCo
is imported). Python-API users call the same function first thing, with the same keywords; code
that needs a setting calls :func:`ensure`, which applies the defaults once if nobody configured
(importing an oprl module changes nothing in the process).

What is chosen:

* ``OMP_WAIT_POLICY=PASSIVE`` (unless set in the environment): on a shared or oversubscribed
  CPU, OpenMP threads that spin while waiting for a descheduled peer make torch several times
  slower (measured: PERFORMANCE.md, "Measurements behind defaults"); sleeping waits cost
  microseconds. OpenMP reads it when torch is imported, so it only
  takes effect when :func:`configure` runs before ``import torch``.
* ``MUJOCO_GL``, the offscreen OpenGL platform for rendering MuJoCo (unless set in the
  environment): ``egl`` when an EGL library loads, else ``osmesa`` when an OSMesa library loads
  (``PYOPENGL_PLATFORM=osmesa`` with it), else unset (rendering MuJoCo then fails with a message
  saying what to install). MuJoCo reads it when its first GL context is made.
* torch's intra-op threads for oprl's own work: ``threads``, else ``OPRL_THREADS``, else the CPUs
  this process may run on (torch sizes its pool from the host's cores; in a container or under
  ``taskset`` that can be far more than we get, and oversubscribed threads are much slower).
  Applied when torch is first needed (:func:`apply_torch_threads`), so that ``oprl --help``
  does not pay for importing torch. Training picks its own count per algorithm
  (:func:`oprl_cli.rl.train.default_threads`, ``--threads``).
* glibc's allocator (:func:`tune_allocator`): freed large blocks are kept
  for reuse instead of being unmapped after every training step.

Also here, because every layer needs them: :func:`set_threads` (torch's intra-op threads for
one training) and :func:`deferred_interrupt` (Ctrl-C held back while a file is written).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import platform
import signal
import sys
import threading
from dataclasses import asdict, dataclass

#: shared libraries tried, in order, to see whether a GL platform is present
EGL_LIBRARIES = ("libEGL.so.1", "libEGL.so")
OSMESA_LIBRARIES = ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so")


@dataclass
class Settings:
    """What :func:`configure` chose (``oprl`` keeps it for the process)."""

    omp_wait_policy: str | None  # the value in the environment after configure
    omp_wait_policy_effective: bool  # False: torch was imported before configure ran
    mujoco_gl: str | None  # "egl", "osmesa", a user's choice, or None (no GL platform found)
    mujoco_gl_reason: str  # why that one
    threads: int  # torch intra-op threads for oprl's work (applied lazily)
    allocator_tuned: bool  # glibc malloc tuned (False off glibc or when not asked)

    def to_json(self) -> dict:
        return asdict(self)


_SETTINGS: Settings | None = None
_THREADS_EXPLICIT = False  # threads asked for (argument or OPRL_THREADS), not just a cap
_TORCH_THREADS_APPLIED = False


def available_cpus() -> int:
    """The CPUs this process may run on (its affinity mask), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _loads(names: tuple[str, ...]) -> str | None:
    """The first of ``names`` that the dynamic linker loads, or None."""
    for name in names:
        try:
            ctypes.CDLL(name)
        except OSError:
            continue
        return name
    return None


def choose_gl(environ=None) -> tuple[str | None, str]:
    """(MUJOCO_GL value, reason): the user's choice, else EGL, else OSMesa, else None."""
    env = os.environ if environ is None else environ
    user = env.get("MUJOCO_GL")
    if user:
        return user, "MUJOCO_GL set in the environment"
    lib = _loads(EGL_LIBRARIES)
    if lib:
        return "egl", f"{lib} loads"
    lib = _loads(OSMESA_LIBRARIES)
    if lib:
        return "osmesa", f"no EGL library ({', '.join(EGL_LIBRARIES)}); {lib} loads"
    return None, (f"neither EGL ({', '.join(EGL_LIBRARIES)}) nor OSMesa "
                  f"({', '.join(OSMESA_LIBRARIES)}) loads; install libegl1 or libosmesa6")


def configure(*, threads: int | None = None, gl: str | None = None,
              tune_malloc: bool = True) -> Settings:
    """Choose the process settings (see the module docstring) and return them.

    ``threads``: torch threads for oprl's work (default: ``OPRL_THREADS`` or the available
    CPUs). ``gl``: force a MuJoCo GL platform ("egl", "osmesa", ...; default: the environment's
    ``MUJOCO_GL`` or the first that loads). ``tune_malloc``: tune glibc's allocator. Calling it
    again re-chooses (environment variables already set stay as they are).
    """
    global _SETTINGS, _THREADS_EXPLICIT, _TORCH_THREADS_APPLIED
    torch_loaded = "torch" in sys.modules
    if not torch_loaded:
        os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    if gl:
        os.environ["MUJOCO_GL"] = gl
    mujoco_gl, reason = choose_gl()
    if mujoco_gl and not os.environ.get("MUJOCO_GL"):
        os.environ["MUJOCO_GL"] = mujoco_gl
        if mujoco_gl == "osmesa":
            os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    want = os.environ.get("OPRL_THREADS", "")
    _THREADS_EXPLICIT = bool(threads and threads > 0) or (want.isdigit() and int(want) > 0)
    if threads is None or threads <= 0:
        threads = int(want) if want.isdigit() and int(want) > 0 else available_cpus()
    tuned = tune_allocator() if tune_malloc else False
    _SETTINGS = Settings(omp_wait_policy=os.environ.get("OMP_WAIT_POLICY"),
                         omp_wait_policy_effective=not torch_loaded,
                         mujoco_gl=os.environ.get("MUJOCO_GL") or None, mujoco_gl_reason=reason,
                         threads=int(threads), allocator_tuned=tuned)
    _TORCH_THREADS_APPLIED = False
    if torch_loaded:
        apply_torch_threads()
    return _SETTINGS


def ensure() -> Settings:
    """The process settings; :func:`configure` with its defaults if nobody has called it."""
    return _SETTINGS if _SETTINGS is not None else configure()


def settings() -> Settings | None:
    """The settings :func:`configure` chose, or None before it ran."""
    return _SETTINGS


def apply_torch_threads() -> int:
    """Set torch's intra-op threads to the configured count (once; lowering torch's default, or
    any change when asked for explicitly). Imports torch. Returns the count in use."""
    global _TORCH_THREADS_APPLIED
    s = ensure()
    import torch

    if not _TORCH_THREADS_APPLIED:
        _TORCH_THREADS_APPLIED = True
        if _THREADS_EXPLICIT or torch.get_num_threads() > s.threads:
            torch.set_num_threads(s.threads)
    return torch.get_num_threads()


_ALLOCATOR_TUNED = False


def tune_allocator() -> bool:
    """Let glibc's malloc keep freed memory for reuse instead of handing it back to the kernel.

    By default blocks above a (dynamic) threshold are mmap-ed and unmapped again on free, and
    free memory at the top of the heap is trimmed; a training step that allocates and frees
    tens of MB of activations then pays for page faults on fresh zeroed pages every step
    (measured: CQL at batch 256, about 12,000 minor faults per step). Raising the mmap threshold
    to 32 MB and the trim threshold to 512 MB removes them; the process keeps its peak heap.
    Process-wide, idempotent; a no-op (False) off glibc.
    """
    global _ALLOCATOR_TUNED
    if _ALLOCATOR_TUNED:
        return True
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        libc = ctypes.CDLL(None)
        m_trim_threshold, m_mmap_threshold = -1, -3
        ok = libc.mallopt(m_mmap_threshold, 32 << 20) == 1
        ok = libc.mallopt(m_trim_threshold, 512 << 20) == 1 and ok
    except (OSError, AttributeError):
        return False
    _ALLOCATOR_TUNED = ok
    return ok


def set_threads(n: int | None = None) -> int:
    """Set torch's intra-op threads: ``n``, or min(cores, 4) when ``n`` is None or <= 0.

    (The training driver picks per algorithm, see :func:`oprl_cli.rl.train.default_threads`.)
    Returns the number set.
    """
    import torch  # lazy: this module is imported by `oprl --help`, which must not load torch

    if n is None or n <= 0:
        n = max(1, min(os.cpu_count() or 1, 4))
    torch.set_num_threads(int(n))
    return int(n)


@contextlib.contextmanager
def deferred_interrupt():
    """Hold back Ctrl-C (SIGINT) until the block is done, then raise KeyboardInterrupt.

    So that a file being written (an answer, a policy, a checkpoint) is written whole: a
    KeyboardInterrupt inside h5py's write could also leave HDF5 in a state that hangs at exit.
    A no-op outside the main thread and when SIGINT is ignored or not Python's to handle.
    """
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) in (signal.SIG_IGN, signal.SIG_DFL, None):
        yield
        return
    got: list[int] = []
    old = signal.signal(signal.SIGINT, lambda signum, frame: got.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        if got:
            raise KeyboardInterrupt
