"""Helpers shared by every file kind: provenance, atomic writes, hashing, safe opening."""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import math
import os
import shlex
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import h5py
import numpy as np

from oprl_cli.errors import FormatError
from oprl_cli.formats.schema import Schema, validate
from oprl_cli.formats.sources import dataset_hash_path
from oprl_cli.version import __version__

_HASH_CACHE: dict[tuple[str, int, int], str] = {}


def sha256_file(path: str | os.PathLike) -> str:
    """SHA-256 of a file (for a Minari folder or id: of its ``data/main_data.hdf5``)."""
    p = Path(path)
    if not p.exists():  # a dataset named by Minari id: the one place that resolves ids
        p = dataset_hash_path(path)
    if p.is_dir():
        p = p / "data" / "main_data.hdf5" if (p / "data").is_dir() else p / "main_data.hdf5"
    st = p.stat()
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns)
    if key in _HASH_CACHE:
        return _HASH_CACHE[key]
    h = hashlib.sha256()
    with open(p, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 22), b""):
            h.update(chunk)
    _HASH_CACHE[key] = h.hexdigest()
    return _HASH_CACHE[key]


@dataclass
class Provenance:
    """What made a file: recorded as root attributes of every file oprl writes."""

    inputs: dict[str, str] = field(default_factory=dict)  # path -> sha256
    seed: int = -1
    command: str = ""

    @classmethod
    def make(cls, inputs: list[str | os.PathLike] | None = None, seed: int | None = None,
             command: str | None = None) -> "Provenance":
        ins = {}
        for p in inputs or []:
            ins[str(p)] = sha256_file(p)
        cmd = command if command is not None else current_command()
        return cls(inputs=ins, seed=-1 if seed is None else int(seed), command=cmd)

    def attrs(self, kind: str, version: int) -> dict:
        return {
            "kind": kind,
            "schema_version": int(version),
            "oprl_version": __version__,
            "command": self.command,
            "inputs": json.dumps(self.inputs, sort_keys=True),
            "seed": int(self.seed),
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        }


_COMMAND: list[str] | None = None


def set_command(args: list[str]) -> None:
    """Record the command line being run (``oprl`` + its arguments) for provenance."""
    global _COMMAND
    _COMMAND = ["oprl", *args]


def current_command() -> str:
    if _COMMAND is not None:
        return shlex.join(_COMMAND)
    argv = list(sys.argv)
    if argv and argv[0].endswith(("oprl", "__main__.py")):
        argv[0] = "oprl"
    return shlex.join(argv)


def read_provenance(h5) -> dict:
    """Root provenance attributes of an open file as plain Python values."""
    out = {}
    for k in ("kind", "schema_version", "oprl_version", "command", "inputs", "seed", "created"):
        if k in h5.attrs:
            v = h5.attrs[k]
            if isinstance(v, bytes):
                v = v.decode()
            if isinstance(v, np.generic):
                v = v.item()
            if k == "inputs":
                try:
                    v = json.loads(v)
                except (TypeError, ValueError):
                    pass
            out[k] = v
    return out


def jsonable(o, nonfinite: str = "null"):
    """Plain JSON values, recursively: oprl's one JSON sanitiser (files, ``--json`` output,
    summaries). numpy scalars and arrays become Python values, paths strings, dict keys
    strings; a non-finite float (not JSON) becomes null (``nonfinite="null"``) or the string
    ``"inf"`` / ``"-inf"`` (NaN still null; ``nonfinite="string"``, the learn-reward
    summary's convention)."""
    if isinstance(o, dict):
        return {str(k): jsonable(v, nonfinite) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v, nonfinite) for v in o]
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist(), nonfinite)
    if isinstance(o, os.PathLike):
        return os.fspath(o)
    if isinstance(o, float) and not math.isfinite(o):
        if nonfinite == "null" or math.isnan(o):
            return None
        return "inf" if o > 0 else "-inf"
    return o


def write_attrs(h5, attrs: dict) -> None:
    for k, v in attrs.items():
        if isinstance(v, (dict, list, tuple)):
            v = json.dumps(v, sort_keys=True)
        h5.attrs[k] = v


def json_attr(h5, name: str, default=None):
    if name not in h5.attrs:
        return default
    v = h5.attrs[name]
    if isinstance(v, bytes):
        v = v.decode()
    try:
        return json.loads(v)
    except (TypeError, ValueError):
        return default


def str_attr(h5, name: str, default: str | None = None) -> str | None:
    if name not in h5.attrs:
        return default
    v = h5.attrs[name]
    return v.decode() if isinstance(v, bytes) else str(v)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it over ``path`` only on success.

    Works for files and folders. A crash or exception leaves no partial output behind.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    os.close(fd)
    os.unlink(tmp)
    tmp_p = Path(tmp)
    try:
        yield tmp_p
        if dest.is_dir() and tmp_p.is_dir():
            import shutil

            old = dest.with_name(f".{dest.name}.old-{os.getpid()}")
            os.rename(dest, old)
            os.rename(tmp_p, dest)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp_p, dest)
    finally:
        if tmp_p.exists():
            if tmp_p.is_dir():
                import shutil

                shutil.rmtree(tmp_p, ignore_errors=True)
            else:
                tmp_p.unlink()


@contextlib.contextmanager
def create_h5(path: str | os.PathLike, schema: Schema, prov: Provenance,
              extra_attrs: dict | None = None) -> Iterator[h5py.File]:
    """Create an HDF5 file of ``schema``'s kind atomically, with provenance attributes."""
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as h5:
            write_attrs(h5, prov.attrs(schema.kind, schema.version))
            if extra_attrs:
                write_attrs(h5, extra_attrs)
            yield h5


def open_h5(path: str | os.PathLike, mode: str = "r") -> h5py.File:
    """Open an HDF5 file with one-line errors for missing, unreadable or non-HDF5 files."""
    p = Path(path)
    if not p.exists():
        raise FormatError(p, "no such file", "check the path")
    if p.is_dir():
        raise FormatError(p, "is a folder, expected an HDF5 file", "pass the file inside it")
    try:
        return h5py.File(p, mode)
    except OSError as e:
        msg = str(e)
        if "truncated" in msg.lower():
            why = "is truncated (an interrupted copy or write?)"
        elif "signature" in msg.lower() or "not an hdf5" in msg.lower():
            why = "is not an HDF5 file"
        else:
            why = f"cannot be opened as HDF5 ({msg.splitlines()[0] if msg else 'unknown error'})"
        raise FormatError(p, why, "re-create or re-copy the file") from e


def peek_kind(path: str | os.PathLike) -> str | None:
    """The ``kind`` root attribute of an oprl HDF5 file, or None for other HDF5 files."""
    with open_h5(path) as h5:
        v = h5.attrs.get("kind")
    if v is None:
        return None
    return v.decode() if isinstance(v, bytes) else str(v)


@contextlib.contextmanager
def open_kind(path: str | os.PathLike, schema: Schema) -> Iterator[tuple[h5py.File, dict]]:
    """Open and validate a file of ``schema``'s kind; yield (file, bound shape symbols)."""
    h5 = open_h5(path)
    try:
        bound = validate(h5, schema, str(path))
        yield h5, bound
    finally:
        h5.close()


def read_array(h5, name: str, path: str, dtype=None) -> np.ndarray:
    """Read a dataset fully; NaN or inf in float data is a format error."""
    a = h5[name][()]
    if dtype is not None:
        a = a.astype(dtype, copy=False)
    if a.dtype.kind == "f" and a.size and not np.isfinite(a).all():
        bad = int((~np.isfinite(a)).sum())
        raise FormatError(path, f"dataset '{name}' has {bad} NaN or infinite values",
                          "clean the data or re-create the file")
    return a


def strict_dumps(obj, **kw) -> str:
    """Strict JSON text of :func:`jsonable` ``(obj)``: no Infinity / NaN tokens."""
    return json.dumps(jsonable(obj), allow_nan=False, **kw)
