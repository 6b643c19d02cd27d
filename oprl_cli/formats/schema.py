"""Declarative schemas for oprl's HDF5 file kinds.

Each file kind declares a :class:`Schema`: its root attributes and its datasets with dtype and
symbolic shape. The same object validates files on read (:func:`validate`) and renders the
tables in ``formats/<kind>.md`` (:func:`markdown_tables`), so a test can keep the documents true
to the code.

Shapes are written with symbols, e.g. ``(P, 2)``: every ``P`` in one file must have the same
length, and literal numbers must match exactly; a trailing ``...`` allows any further axes.
dtype ``number`` accepts any integer or float type.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from oprl_cli.errors import FormatError

# dtype names used in schemas -> numpy kind letters accepted on read
_DTYPE_KINDS = {
    "float32": "f",
    "float64": "f",
    "float": "f",
    "int64": "iu",
    "int32": "iu",
    "int": "iu",
    "int8": "iu",
    "uint8": "u",
    "bool": "b",
    "str": "SOU",
    "number": "fiu",
}


@dataclass(frozen=True)
class Field:
    """One HDF5 dataset inside a file kind."""

    path: str
    dtype: str
    shape: str
    doc: str
    required: bool = True

    def dims(self) -> list[str]:
        inner = self.shape.strip().strip("()").strip()
        if not inner:
            return []
        return [d.strip() for d in inner.split(",") if d.strip()]


@dataclass(frozen=True)
class Attr:
    """One root attribute (scalars; JSON text where ``type`` says json)."""

    name: str
    type: str  # "str", "int", "float", "json"
    doc: str
    required: bool = True


# Root attributes carried by every file oprl writes.
COMMON_ATTRS: tuple[Attr, ...] = (
    Attr("kind", "str", "file kind, e.g. `dataset`, `pool`"),
    Attr("schema_version", "int", "version of this kind's schema"),
    Attr("oprl_version", "str", "version of oprl that wrote the file"),
    Attr("command", "str", "the command line that made the file"),
    Attr("inputs", "json", "object mapping each input file's path to its SHA-256 (hex)"),
    Attr("seed", "int", "seed of every random choice made (-1 when none was made)"),
    Attr("created", "str", "UTC time of writing, ISO 8601"),
)


@dataclass(frozen=True)
class Schema:
    kind: str
    version: int
    fields: tuple[Field, ...]
    attrs: tuple[Attr, ...] = ()
    groups: tuple[str, ...] = field(default=())  # free-form groups allowed (e.g. "infos")

    def all_attrs(self) -> tuple[Attr, ...]:
        return COMMON_ATTRS + self.attrs


def _kind_ok(dtype: np.dtype, name: str) -> bool:
    kinds = _DTYPE_KINDS[name]
    if dtype.kind in kinds:
        return True
    # h5py stores variable-length strings as object dtype
    return name == "str" and dtype.kind == "O"


def validate(h5, schema: Schema, path: str) -> dict[str, int]:
    """Check an open h5py File against ``schema``; return the bound shape symbols.

    Raises :class:`FormatError` naming ``path`` on the first problem found.
    """
    kind = _attr_str(h5.attrs.get("kind"))
    if kind != schema.kind:
        raise FormatError(
            path,
            f"is an oprl '{kind}' file, not a '{schema.kind}' file" if kind else
            f"is not an oprl '{schema.kind}' file (no 'kind' attribute)",
            f"pass a {schema.kind} file",
        )
    ver = h5.attrs.get("schema_version")
    if ver is None or int(ver) > schema.version:
        raise FormatError(path, f"has {schema.kind} schema version {ver}, this oprl reads up to "
                          f"{schema.version}", "upgrade oprl or re-create the file")
    for a in schema.all_attrs():
        if a.required and a.name not in h5.attrs:
            raise FormatError(path, f"is missing root attribute '{a.name}'",
                              "re-create the file with oprl")
    bound: dict[str, int] = {}
    for f in schema.fields:
        if f.path not in h5:
            if f.required:
                raise FormatError(path, f"is missing dataset '{f.path}' ({f.doc})",
                                  "re-create the file with oprl")
            continue
        d = h5[f.path]
        if not hasattr(d, "shape") or not hasattr(d, "dtype"):
            raise FormatError(path, f"'{f.path}' is a group, expected a dataset",
                              "re-create the file with oprl")
        if not _kind_ok(d.dtype, f.dtype):
            raise FormatError(path, f"dataset '{f.path}' has dtype {d.dtype}, expected {f.dtype}",
                              "re-create the file with oprl")
        dims = f.dims()
        if dims and dims[-1] == "...":
            dims = dims[:-1]
            shape_ok = len(d.shape) >= len(dims)
        else:
            shape_ok = len(dims) == len(d.shape)
        if not shape_ok:
            raise FormatError(path, f"dataset '{f.path}' has shape {d.shape}, expected {f.shape}",
                              "re-create the file with oprl")
        for sym, n in zip(dims, d.shape):
            if sym.isdigit():
                if int(sym) != n:
                    raise FormatError(path, f"dataset '{f.path}' has shape {d.shape}, expected "
                                      f"{f.shape}", "re-create the file with oprl")
            elif sym in bound and bound[sym] != n:
                raise FormatError(path, f"dataset '{f.path}' has {n} rows along '{sym}' but "
                                  f"other datasets have {bound[sym]}", "the file is inconsistent; "
                                  "re-create it with oprl")
            else:
                bound[sym] = n
    return bound


def _attr_str(v) -> str | None:
    if v is None:
        return None
    if isinstance(v, bytes):
        return v.decode()
    return str(v)


def markdown_tables(schema: Schema) -> str:
    """The generated part of ``formats/<kind>.md``."""
    lines = [f"Schema version: {schema.version}", "", "### Root attributes", "",
             "| name | type | required | meaning |", "|---|---|---|---|"]
    for a in schema.all_attrs():
        lines.append(f"| `{a.name}` | {a.type} | {'yes' if a.required else 'no'} | {a.doc} |")
    lines += ["", "### Datasets", "", "| path | dtype | shape | required | meaning |",
              "|---|---|---|---|---|"]
    for f in schema.fields:
        lines.append(f"| `{f.path}` | {f.dtype} | `{f.shape}` | {'yes' if f.required else 'no'} "
                     f"| {f.doc} |")
    if schema.groups:
        lines += ["", "Free-form groups: " + ", ".join(f"`{g}/`" for g in schema.groups)]
    return "\n".join(lines) + "\n"
