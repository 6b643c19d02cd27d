"""Shared test helpers: run the CLI in-process or as a subprocess."""

from __future__ import annotations

import io
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "2")
# before any test module imports torch: sleeping (not spinning) OpenMP waits; spinning threads
# made torch 10-30x slower on the shared 2-core machine (see oprl_cli/__init__.py)
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


@dataclass
class Result:
    code: int
    out: str
    err: str


def run_cli(*args: str, input: str | None = None, cwd: str | Path | None = None,
            env: dict | None = None, timeout: float = 600) -> Result:
    """Run ``python -m oprl_cli ARGS`` in a subprocess (the real entry point, real streams)."""
    e = dict(os.environ)
    e.update(env or {})
    p = subprocess.run([sys.executable, "-m", "oprl_cli", *map(str, args)], input=input,
                       capture_output=True, text=True, cwd=cwd, env=e, timeout=timeout)
    return Result(p.returncode, p.stdout, p.stderr)


def run_inproc(*args: str, input: str | None = None, capsys=None,
               monkeypatch=None) -> Result:
    """Run ``oprl ARGS`` inside this process (fast: no interpreter or torch start-up).

    Needs pytest's ``capsys`` and ``monkeypatch`` fixtures. The process settings a command
    makes (``--precision``, ``--device``) are undone when the test ends, so that a later test
    in the same process does not inherit them (``--precision auto`` is bfloat16 where the CPU
    has it, which made test_fit_reward fail after test_api in one process).
    """
    from oprl_cli import device
    from oprl_cli.cli import main
    from oprl_cli.reward import model

    monkeypatch.setattr(model, "DEFAULT_PRECISION", model.DEFAULT_PRECISION)
    monkeypatch.setattr(device, "_CURRENT", list(device._CURRENT))
    if input is not None:
        monkeypatch.setattr(sys, "stdin", io.StringIO(input))
    code = 0
    try:
        main([str(a) for a in args])
    except SystemExit as e:
        code = int(e.code or 0)
    c = capsys.readouterr()
    return Result(code, c.out, c.err)


@pytest.fixture
def cli(capsys, monkeypatch):
    """In-process CLI runner: ``cli("info", path)`` -> Result(code, out, err)."""

    def _run(*args, input=None):
        return run_inproc(*args, input=input, capsys=capsys, monkeypatch=monkeypatch)

    return _run


def slow_scale(small, full):
    """Size for slow end-to-end checks: small in CI, full with OPRL_SLOW=1."""
    return full if os.environ.get("OPRL_SLOW") == "1" else small
