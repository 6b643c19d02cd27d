"""Paths: derived output names, and a private temporary folder for third-party calls.

Derived output names: where a command (or an API call) writes when no ``-o`` is given.

One place for the rule: beside the input, ``<input-stem>.<tag><ext>``, with the previous
stage's tag (``.pool``, ``.queries``, ...) dropped from the stem, numbered (``-2``, ``-3``...)
rather than overwriting; an explicit output must not exist unless ``force``.
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
from pathlib import Path

from oprl_cli.errors import OprlError
from oprl_cli.formats.sources import is_minari_id


def _strip_suffixes(p: Path) -> str:
    name = p.name
    for suf in (".h5", ".hdf5"):
        if name.endswith(suf):
            return name[: -len(suf)]
    return name


def derive_output(out: Path | None, input_path: str | Path | None, tag: str, ext: str = ".h5",
                  force: bool = False) -> Path:
    """Where a command writes.

    With ``-o``: that path; it must not exist unless ``--force``. Without: beside the input as
    ``<input-stem>.<tag><ext>``, numbered (``-2``, ``-3``...) rather than overwriting.
    """
    if out is not None:
        out = Path(out)
        if out.exists() and not force:
            raise OprlError(f"{out}: already exists; pass --force to overwrite it or choose "
                            "another -o")
        return out
    base = Path(input_path) if input_path is not None else Path.cwd() / "oprl"
    if input_path is not None and not base.exists():
        if is_minari_id(input_path):  # a dataset in the Minari root: write here, by its name
            base = Path.cwd() / base.name
    base = base.parent / _strip_suffixes(base) if base.name else base
    stem = base.name
    for old in (".pool", ".queries", ".labels", ".reward", ".relabeled", ".policy", ".eval"):
        if stem.endswith(old):
            stem = stem[: -len(old)]
    cand = base.parent / f"{stem}.{tag}{ext}"
    if force or not cand.exists():
        return cand
    i = 2
    while (base.parent / f"{stem}.{tag}-{i}{ext}").exists():
        i += 1
    return base.parent / f"{stem}.{tag}-{i}{ext}"


def checkpoint_path_for(output: str | Path) -> Path:
    """``policy.h5`` -> ``policy.ckpt.h5`` (beside it)."""
    out = Path(output)
    name = out.name
    for suf in (".h5", ".hdf5"):
        if name.endswith(suf):
            name = name[: -len(suf)]
            break
    return out.with_name(f"{name}.ckpt.h5")


@contextlib.contextmanager
def maze_xml_sandbox():
    """Within the block, :mod:`tempfile` makes its files in a private folder, removed on exit.

    For third-party calls that build maze environments themselves (see
    :mod:`oprl_cli.envs.compat`): the maze XML they leave "beside" their
    ``TemporaryDirectory`` lands in that private folder and goes with it. Sets the process-wide ``tempfile.tempdir`` for the block's duration (restored
    after, also on an exception), so use it around one call, not around threads. Yields the
    folder's path.
    """
    old = tempfile.tempdir
    folder = tempfile.mkdtemp(prefix="oprl-env-")
    tempfile.tempdir = folder
    try:
        yield folder
    finally:
        tempfile.tempdir = old
        shutil.rmtree(folder, ignore_errors=True)
