"""Process-level settings for training: torch's thread count and glibc's allocator.

* :func:`set_threads` -- torch's intra-op threads (the training driver picks per algorithm, see
  :func:`oprl_cli.rl.train.default_threads`).
* :func:`tune_allocator` -- keeps glibc from returning large freed blocks to the kernel after
  every step (CQL's big critic batches otherwise page-fault on every allocation).

Process-wide defaults chosen once at start-up (MUJOCO_GL, OMP_WAIT_POLICY, ...) live in
:mod:`oprl_cli.runtime`.
"""

from __future__ import annotations

import ctypes
import os
import platform

import torch


def set_threads(n: int | None = None) -> int:
    """Set torch's intra-op threads: ``n``, or min(cores, 4) when ``n`` is None or <= 0.

    (The training driver picks per algorithm, see :func:`oprl_cli.rl.train.default_threads`.)
    Returns the number set.
    """
    if n is None or n <= 0:
        n = max(1, min(os.cpu_count() or 1, 4))
    torch.set_num_threads(int(n))
    return int(n)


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
