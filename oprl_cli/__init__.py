"""oprl: offline preference-based reward learning (OPRL, Shin, Dragan & Brown, TMLR 2023)."""

# Importing oprl changes nothing in the process: process settings (OMP_WAIT_POLICY, MUJOCO_GL,
# threads, allocator) are chosen by oprl_cli.runtime.configure(), which `oprl` calls first thing
# and Python-API users call themselves (before importing torch).
from oprl_cli.runtime import configure  # noqa: E402,F401

__version__ = "0.1.0"
