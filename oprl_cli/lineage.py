"""Following files' provenance back to the files they came from.

Every oprl file records its inputs (path as given, SHA-256). A labels file records the queries
it answered, and those record their pool; so the pool a labels file's ``pair_index`` refers to
(``pool_sha256``) can be found without being named again. :func:`labels_pool` does that for
``oprl info`` and ``fit-reward`` (which measures held-out accuracy on that pool's held-out pairs
when the dataset carries its ground-truth rewards).
"""

from __future__ import annotations

import os
from pathlib import Path

from oprl_cli.errors import OprlError
from oprl_cli.formats.common import open_h5, peek_kind, read_provenance, sha256_file
from oprl_cli.relabelling import is_relabelled


def file_provenance(path) -> dict:
    """The root provenance attributes of an oprl file (``{}`` when it cannot be read)."""
    try:
        with open_h5(path) as h5:
            return read_provenance(h5)
    except (OprlError, OSError):
        return {}


def _candidates(recorded: str, *bases: Path) -> list[Path]:
    """A path as recorded (relative to the directory it was run in), then relative to the
    folders of the files that recorded it."""
    p = Path(recorded)
    out = [p]
    if not p.is_absolute():
        out += [b / p for b in bases]
    seen, uniq = set(), []
    for c in out:
        k = os.path.abspath(c)
        if k not in seen:
            seen.add(k)
            uniq.append(c)
    return uniq


def _same_file(path: Path, sha256: str) -> bool:
    try:
        return path.is_file() and sha256_file(path) == sha256
    except OSError:
        return False


def labels_pool(labels, labels_path) -> tuple[str | None, str]:
    """``(pool path, how it was found)`` for the pool that ``labels.pool_sha256`` names, found
    through the labels file's provenance (its queries inputs and their ``pool`` attribute, or a
    pool input); ``(None, why not)`` when there is none to find."""
    want = getattr(labels, "pool_sha256", None)
    if not want:
        return None, "the labels refer to no single pool"
    lp = Path(labels_path)
    inputs = (file_provenance(lp).get("inputs") or {})
    if not isinstance(inputs, dict):
        inputs = {}
    for rec in inputs:
        for q in _candidates(rec, lp.parent):
            try:
                kind = peek_kind(q) if q.is_file() else None
            except (OprlError, OSError):
                kind = None
            if kind == "pool" and _same_file(q, want):
                return str(q), f"an input of {lp}"
            if kind != "queries":
                continue
            from oprl_cli.formats.queries import read_queries

            try:
                qs = read_queries(q)
            except (OprlError, OSError):
                continue
            if qs.pool_sha256 != want:
                continue
            for pp in _candidates(str(qs.pool), q.parent, lp.parent):
                if _same_file(pp, want):
                    return str(pp), f"through {q}, the queries {lp} answers"
            break
    return None, (f"the pool (SHA-256 {want[:12]}...) is not found through {lp}'s provenance; "
                  "pass --pool")


def has_ground_truth_rewards(ds) -> bool:
    """Whether the dataset's stored rewards are its ground truth (not relabelled)."""
    return not is_relabelled(ds.meta or {})
