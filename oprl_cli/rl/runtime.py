"""Process-level settings for training: torch's thread count and glibc's allocator.

* :func:`set_threads` -- torch's intra-op threads (the training driver picks per algorithm, see
  :func:`oprl_cli.rl.train.default_threads`).
* :func:`tune_allocator` -- keeps glibc from returning large freed blocks to the kernel after
  every step (CQL's big critic batches otherwise page-fault on every allocation).

Process-wide defaults chosen once at start-up (MUJOCO_GL, OMP_WAIT_POLICY, ...) live in
:mod:`oprl_cli.runtime`.
"""

from __future__ import annotations

import os

import torch

from oprl_cli.runtime import tune_allocator  # noqa: F401 - re-exported (no torch needed)


def set_threads(n: int | None = None) -> int:
    """Set torch's intra-op threads: ``n``, or min(cores, 4) when ``n`` is None or <= 0.

    (The training driver picks per algorithm, see :func:`oprl_cli.rl.train.default_threads`.)
    Returns the number set.
    """
    if n is None or n <= 0:
        n = max(1, min(os.cpu_count() or 1, 4))
    torch.set_num_threads(int(n))
    return int(n)
