"""Every file kind oprl reads or writes, with its validation. The only package importing h5py.

Each kind lives in its own module with a ``SCHEMA`` (see :mod:`oprl_cli.formats.schema`), a
reader and a writer. ``formats/<kind>.md`` at the top of the repository documents each kind;
``tests/test_docs_drift.py`` keeps the documents equal to the schemas.
"""

from __future__ import annotations

import importlib

# kind -> module that owns it
KIND_MODULES: dict[str, str] = {
    "dataset": "oprl_cli.formats.dataset_type",
    "pool": "oprl_cli.formats.pool",
    "queries": "oprl_cli.formats.queries",
    "labels": "oprl_cli.formats.labels",
    "reward-model": "oprl_cli.formats.reward_model",
    "policy": "oprl_cli.formats.policy",
    "eval-report": "oprl_cli.formats.eval_report",
}


def schema_for(kind: str):
    return importlib.import_module(KIND_MODULES[kind]).SCHEMA


def kind_module(kind: str):
    return importlib.import_module(KIND_MODULES[kind])
