"""oprl: offline preference-based reward learning (OPRL, Shin, Dragan & Brown, TMLR 2023)."""

import os as _os

# On a shared or oversubscribed CPU, OpenMP threads that spin while waiting for a descheduled
# peer make torch 5-10x slower (measured: one reward refit+rescore round 12.6 s spinning vs
# 2.9 s passive at load 7 on 2 cores); sleeping waits cost microseconds. Must be set before
# torch is imported; an explicit OMP_WAIT_POLICY in the environment wins.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
