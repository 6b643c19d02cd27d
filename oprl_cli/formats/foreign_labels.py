"""Preference label sets in other tools' layouts: Uni-RLHF, Preference Transformer, LiRE, npz.

These files name a pair by the start indices of its two segments, one segment length ``L`` for
the whole set, and a label ``0`` = first better, ``1`` = second better, ``-1`` = equally good
(:class:`ForeignLabels`). Their indices are rows of ``d4rl.qlearning_dataset`` -- the raw file
with every timeout row (and the very last row) dropped -- not rows of the file itself;
:func:`qlearning_rows` maps them onto the rows of an oprl dataset, and :func:`to_labels` /
:func:`from_labels` convert to and from an ordinary oprl :class:`~oprl_cli.formats.labels.Labels`.
A segment whose rows would cross an episode end (or include a dropped timeout row) cannot be a
snippet and is refused with a count. See ``formats/foreign-labels.md``.

Layouts (the exact names and dtypes are those their public code reads and writes):

* ``uni-rlhf``: a folder of three pickles
  ``{human_label|indices_1|indices_2}_domain_<d>_env_<env>_num_<N>_len_<L>_<uuid>.pkl``;
  ``human_label`` int64 ``(N,)``, indices int64 ``(N,)``.
* ``uni-rlhf-fake``: the same with ``fake_label`` float64 ``(N, 2)`` (``[1, 0]`` first better,
  ``[0, 1]`` second, ``[0.5, 0.5]`` equal) and int32 indices.
* ``pt`` (Preference Transformer): a folder with the extension-less pickles ``indices_num<N>``,
  ``indices_2_num<N>`` (int32 ``(N,)``) and ``label_human`` (a list of ints); the segment
  length is PT's ``--query_len`` and must be given.
* ``lire``: a text file of ``i1 i2 label`` lines, 1 = first better, 2 = equal, 3 = second;
  ranked-list lines ``k [i1, i2, ...]`` (worst to best) become every pair of the list.
* ``npz``: ``indices_1``, ``indices_2``, ``label`` (int, 0 / 1 / -1) and ``segment_length``;
  ``.npy``: one int array ``(N, 3)`` of ``i1, i2, label`` (the length must be given).

Why a restricted unpickler: a pickle is a program -- loading one may call any importable function
(``os.system`` included), so ``pickle.load`` on a file from the internet runs whatever its author
wrote. These layouts only ever hold numpy arrays, lists and numbers, so :class:`SafeUnpickler`
resolves exactly the handful of globals that rebuilding a numpy array needs (see ``_ALLOWED``)
and refuses every other one *before* anything is called; plain containers and numbers need no
global at all. The result is then checked to be numeric. ``.npy`` / ``.npz`` are read with
``allow_pickle=False``.
"""

from __future__ import annotations

import ast
import hashlib
import io
import os
import pickle
import re
import uuid as uuid_mod
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy._core import multiarray as _multiarray, numeric as _numeric

from oprl_cli.errors import FormatError
from oprl_cli.formats.common import atomic_path
from oprl_cli.formats.labels import LABEL_A, LABEL_B, LABEL_EQUAL, LABEL_SKIP, Labels

FORMATS = ("uni-rlhf", "uni-rlhf-fake", "pt", "lire", "npz")
INDEX_SPACES = ("qlearning", "rows")

# ---- restricted unpickling -------------------------------------------------------------------

class UnsafePickle(pickle.UnpicklingError):
    """The pickle names a global outside the allowlist."""


def _latin1_bytes(text, encoding="latin1"):
    """``_codecs.encode`` as protocols 0-2 use it for bytes (``encode(str, 'latin1')``), and
    nothing else: other codecs are refused."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise UnsafePickle(f"_codecs.encode with {type(text).__name__} / {encoding!r}")
    return text.encode("latin1")


#: The only globals a label pickle may name: what ``ndarray.__reduce_ex__`` emits (protocols 0-5,
#: numpy 1.x module names and numpy 2.x ones), numpy scalars, and the latin-1 ``bytes`` of
#: protocols 0-2. Each rebuilds data from bytes and a dtype; none can import, open, execute or
#: call anything else.
_ALLOWED = {
    ("numpy.core.multiarray", "_reconstruct"): _multiarray._reconstruct,
    ("numpy._core.multiarray", "_reconstruct"): _multiarray._reconstruct,
    ("numpy.core.multiarray", "scalar"): _multiarray.scalar,
    ("numpy._core.multiarray", "scalar"): _multiarray.scalar,
    ("numpy.core.numeric", "_frombuffer"): _numeric._frombuffer,  # protocol 5 arrays
    ("numpy._core.numeric", "_frombuffer"): _numeric._frombuffer,
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
    ("_codecs", "encode"): _latin1_bytes,
}


class SafeUnpickler(pickle.Unpickler):
    """Unpickler that resolves only the globals in ``_ALLOWED`` (numpy arrays and scalars)."""

    def find_class(self, module: str, name: str):
        obj = _ALLOWED.get((module, name))
        if obj is None:
            raise UnsafePickle(f"{module}.{name}")
        return obj

    def persistent_load(self, pid):  # noqa: D401 - never resolve external references
        raise UnsafePickle("a persistent reference")


def safe_load_pickle(path: str | os.PathLike):
    """Load a pickle holding only numpy arrays, lists, tuples and numbers; FormatError otherwise."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise FormatError(path, f"cannot be read ({e.strerror or e})", "check the path") from e
    try:
        # latin1: Python 2 pickles of numpy arrays (their str is the array's raw bytes)
        return SafeUnpickler(io.BytesIO(data), encoding="latin1").load()
    except UnsafePickle as e:
        raise FormatError(path, f"is a pickle that refers to {e}, not only to numeric arrays and "
                          "lists; refused without loading it", "label files must hold only "
                          "arrays, lists and numbers (convert it to .npz)") from None
    except Exception as e:  # noqa: BLE001 - any other failure is a damaged / foreign file
        raise FormatError(path, f"is not a readable pickle of arrays ({type(e).__name__}: {e})",
                          "pass the label file itself, or convert it to .npz") from None


def _numeric(obj, path, what: str, ndim: int | tuple = 1) -> np.ndarray:
    """``obj`` (an array or a nested list of numbers) as a numeric array of ``ndim`` dims."""
    ok_types = (list, tuple, np.ndarray, int, float, np.number)
    if not isinstance(obj, ok_types):
        raise FormatError(path, f"holds a {type(obj).__name__} where {what} should be an array "
                          "or list of numbers", "pass the label file itself")
    try:
        a = np.asarray(obj)
        if a.dtype == object:
            a = np.asarray(a.tolist())
    except (ValueError, TypeError) as e:
        raise FormatError(path, f"{what} is not a rectangular array of numbers ({e})",
                          "the file is damaged") from None
    if a.dtype.kind not in "biuf":
        raise FormatError(path, f"{what} has non-numeric dtype {a.dtype}",
                          "label files hold integer indices and numeric labels")
    want = (ndim,) if isinstance(ndim, int) else ndim
    if a.ndim not in want:
        raise FormatError(path, f"{what} has shape {a.shape}, expected {len(want) and want[0]}-D",
                          "pass the label file itself")
    return a


def _indices(obj, path, what: str) -> np.ndarray:
    a = _numeric(obj, path, what)
    if a.dtype.kind == "f":
        if not np.all(np.isfinite(a)) or np.any(a != np.round(a)):
            raise FormatError(path, f"{what} holds non-integer indices", "the file is damaged")
    return a.astype(np.int64)


# ---- the in-memory form ------------------------------------------------------------------------

@dataclass
class ForeignLabels:
    """A foreign label set: starts in the foreign index space, one length, labels 0 / 1 / -1."""

    start_1: np.ndarray
    start_2: np.ndarray
    label: np.ndarray  # int8: 0 = first better, 1 = second better, -1 = equal
    length: int
    fmt: str
    files: list[str] = field(default_factory=list)
    meta: dict = field(default_factory=dict)  # uni-rlhf: domain, env, uuid

    def __post_init__(self):
        self.start_1 = np.asarray(self.start_1, np.int64).reshape(-1)
        self.start_2 = np.asarray(self.start_2, np.int64).reshape(-1)
        self.label = np.asarray(self.label, np.int8).reshape(-1)
        self.length = int(self.length)

    def __len__(self) -> int:
        return int(self.label.shape[0])

    def check(self, where=None) -> None:
        where = where or (self.files[0] if self.files else None)
        n = len(self)
        if self.start_1.shape[0] != n or self.start_2.shape[0] != n:
            raise FormatError(where, f"has {self.start_1.shape[0]} first and "
                              f"{self.start_2.shape[0]} second indices for {n} labels",
                              "the three arrays must have one entry per pair")
        bad = set(np.unique(self.label).tolist()) - {0, 1, -1}
        if bad:
            raise FormatError(where, f"has unknown label values {sorted(bad)}",
                              "labels must be 0 (first better), 1 (second) or -1 (equal)")
        if self.length < 1:
            raise FormatError(where, f"segment length {self.length} is not positive",
                              "pass --segment-length")


# ---- reading ----------------------------------------------------------------------------------

_UNI = re.compile(r"^(?P<role>human_label|fake_label|indices_1|indices_2)_domain_(?P<domain>.+?)"
                  r"_env_(?P<env>.+)_num_(?P<num>\d+)_len_(?P<len>\d+)_(?P<uuid>[^_]+)\.pkl$")
_PT = re.compile(r"^(?P<role>indices|indices_2)_num(?P<num>\d+)$")


def detect_format(path: str | os.PathLike) -> str:
    """The layout of ``path`` (a folder or one of a set's files)."""
    p = Path(path)
    if not p.exists():
        raise FormatError(p, "no such file or folder", "check the path")
    names = [c.name for c in p.iterdir()] if p.is_dir() else [p.name]
    if p.is_file():
        if p.suffix in (".npz", ".npy"):
            return "npz"
        if p.suffix == ".txt":
            return "lire"
    uni = [m for m in map(_UNI.match, names) if m]
    if uni:
        return "uni-rlhf-fake" if any(m["role"] == "fake_label" for m in uni) else "uni-rlhf"
    if p.is_file() and p.parent.is_dir() and (p.name == "label_human" or _PT.match(p.name)):
        return "pt"
    if p.is_dir() and "label_human" in names:
        return "pt"
    raise FormatError(p, "is not a label set oprl knows (Uni-RLHF, Preference Transformer, "
                      "LiRE .txt, .npz/.npy)", "pass --format, or the folder holding the set")


def read_foreign(path: str | os.PathLike, fmt: str | None = None,
                 length: int | None = None) -> ForeignLabels:
    """Read a foreign label set; ``length`` is required where the layout does not record it."""
    fmt = fmt or detect_format(path)
    if fmt not in FORMATS:
        raise FormatError(None, f"unknown label format '{fmt}'", f"use one of {', '.join(FORMATS)}")
    reader = {"uni-rlhf": _read_uni, "uni-rlhf-fake": _read_uni, "pt": _read_pt,
              "lire": _read_lire, "npz": _read_np}[fmt]
    fl = reader(Path(path), fmt, length)
    fl.check()
    return fl


def _need_length(length, path, how: str) -> int:
    if length is None:
        raise FormatError(path, f"does not record the segment length ({how})",
                          "pass --segment-length")
    return int(length)


def _read_uni(p: Path, fmt: str, length) -> ForeignLabels:
    folder = p if p.is_dir() else p.parent
    matches = [m for m in (_UNI.match(c.name) for c in sorted(folder.iterdir())) if m]
    if p.is_file():
        me = _UNI.match(p.name)
        if me is None:
            raise FormatError(p, "is not named like a Uni-RLHF label file "
                              "(<role>_domain_<d>_env_<e>_num_<N>_len_<L>_<uuid>.pkl)",
                              "pass the folder or one of the set's three files")
        key = lambda m: (m["domain"], m["env"], m["num"], m["len"])  # noqa: E731
        same = [m for m in matches if key(m) == key(me)]
        if len({m["role"] for m in same}) != len(same):  # several sets: match the uuid too
            same = [m for m in same if m["uuid"] == me["uuid"]]
        matches = same
    label_role = "fake_label" if fmt == "uni-rlhf-fake" else "human_label"
    sets: dict[tuple, dict] = {}
    for m in matches:
        sets.setdefault((m["domain"], m["env"], m["num"], m["len"]), {}).setdefault(
            m["role"], []).append(m)
    sets = {k: v for k, v in sets.items() if label_role in v}
    if not sets:
        raise FormatError(folder, f"holds no Uni-RLHF '{label_role}_...' file",
                          "pass the folder of the set, or --format uni-rlhf / uni-rlhf-fake")
    if len(sets) > 1 or any(len(v) > 1 for roles in sets.values() for v in roles.values()):
        names = sorted(m.string for roles in sets.values() for v in roles.values() for m in v
                       if m["role"] == label_role)
        raise FormatError(folder, f"holds {len(names)} Uni-RLHF label sets ({', '.join(names)})",
                          "pass one of the set's files instead of the folder")
    (domain, env, num, seg_len), roles = next(iter(sets.items()))
    for r in ("indices_1", "indices_2"):
        if r not in roles:
            raise FormatError(folder / roles[label_role][0].string, f"has no matching '{r}_...' "
                              "file beside it", "the set needs all three pickles")
    files = [folder / roles[r][0].string for r in (label_role, "indices_1", "indices_2")]
    raw = safe_load_pickle(files[0])
    if label_role == "fake_label":
        lab2 = _numeric(raw, files[0], "fake_label", (1, 2))
        if lab2.ndim == 1:
            label = _labels_012(lab2, files[0])
        else:
            if lab2.shape[1] != 2:
                raise FormatError(files[0], f"fake_label has shape {lab2.shape}, expected (N, 2)",
                                  "pass a Uni-RLHF fake label file")
            label = np.full(lab2.shape[0], 99, np.int64)
            label[(lab2[:, 0] == 1) & (lab2[:, 1] == 0)] = 0
            label[(lab2[:, 0] == 0) & (lab2[:, 1] == 1)] = 1
            label[(lab2[:, 0] == 0.5) & (lab2[:, 1] == 0.5)] = -1
            if (label == 99).any():
                raise FormatError(files[0], f"{int((label == 99).sum())} fake labels are not "
                                  "[1, 0], [0, 1] or [0.5, 0.5]", "only hard labels are imported")
    else:
        label = _labels_012(_numeric(raw, files[0], "human_label"), files[0])
    i1 = _indices(safe_load_pickle(files[1]), files[1], "indices_1")
    i2 = _indices(safe_load_pickle(files[2]), files[2], "indices_2")
    if label.shape[0] != int(num):
        raise FormatError(files[0], f"holds {label.shape[0]} labels but its name says num_{num}",
                          "the set is damaged or renamed")
    if length is not None and int(length) != int(seg_len):
        raise FormatError(files[0], f"names segment length {seg_len}, not --segment-length "
                          f"{length}", "drop --segment-length")
    uid = roles[label_role][0]["uuid"]
    return ForeignLabels(i1, i2, label, int(seg_len), fmt, [str(f) for f in files],
                         {"domain": domain, "env": env, "uuid": uid})


def _labels_012(a: np.ndarray, path) -> np.ndarray:
    if a.dtype.kind == "f" and np.any(a != np.round(a)):
        raise FormatError(path, "labels are not whole numbers 0, 1 or -1",
                          "only hard labels are imported")
    return a.astype(np.int64)


def _pt_files(p: Path) -> tuple[Path, Path, Path, int]:
    folder = p if p.is_dir() else p.parent
    found = {}
    for c in sorted(folder.iterdir()):
        m = _PT.match(c.name)
        if m:
            found.setdefault(m["role"], []).append((c, int(m["num"])))
    for r in ("indices", "indices_2"):
        if len(found.get(r, [])) != 1:
            n = len(found.get(r, []))
            raise FormatError(folder, f"holds {n} '{r}_num<N>' files, expected one",
                              "pass a Preference Transformer human_label/<env> folder")
    lab = folder / "label_human"
    if not lab.is_file():
        raise FormatError(folder, "has no 'label_human' file",
                          "pass a Preference Transformer human_label/<env> folder")
    (f1, n1), (f2, n2) = found["indices"][0], found["indices_2"][0]
    if n1 != n2:
        raise FormatError(folder, f"indices_num{n1} and indices_2_num{n2} disagree in N",
                          "the set is damaged")
    return lab, f1, f2, n1


def _read_pt(p: Path, fmt: str, length) -> ForeignLabels:
    lab_f, f1, f2, n = _pt_files(p)
    seg_len = _need_length(length, lab_f.parent, "PT's --query_len; 100 in its README")
    label = _labels_012(_numeric(safe_load_pickle(lab_f), lab_f, "label_human"), lab_f)
    i1 = _indices(safe_load_pickle(f1), f1, "indices")
    i2 = _indices(safe_load_pickle(f2), f2, "indices_2")
    if i1.shape[0] != n:
        raise FormatError(f1, f"holds {i1.shape[0]} indices but its name says num{n}",
                          "the set is damaged or renamed")
    return ForeignLabels(i1, i2, label, seg_len, fmt, [str(lab_f), str(f1), str(f2)])


_LIRE_LABEL = {1: 0, 2: -1, 3: 1}


def _read_lire(p: Path, fmt: str, length) -> ForeignLabels:
    seg_len = _need_length(length, p, "LiRE's files do not")
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise FormatError(p, f"cannot be read as text ({e})", "pass a LiRE label file") from None
    s1, s2, lab = [], [], []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        if "[" in line:
            try:
                _, rest = line.split(None, 1)
                ranked = ast.literal_eval(rest.strip())
                ranked = [int(x) for x in ranked]
            except (ValueError, SyntaxError, TypeError):
                raise FormatError(p, f"line {n} is not 'k [i1, i2, ...]'",
                                  "fix the line") from None
            for a in range(len(ranked)):  # worst to best: every later one is better
                for b in range(a + 1, len(ranked)):
                    s1.append(ranked[a])
                    s2.append(ranked[b])
                    lab.append(1)
            continue
        parts = line.replace(",", " ").split()
        try:
            i1, i2, v = (int(x) for x in parts)
        except ValueError:
            raise FormatError(p, f"line {n} is not 'i1 i2 label' with integers",
                              "fix the line") from None
        if v not in _LIRE_LABEL:
            raise FormatError(p, f"line {n} has label {v}; LiRE uses 1 (first better), 2 "
                              "(equal), 3 (second better)", "fix the line")
        s1.append(i1)
        s2.append(i2)
        lab.append(_LIRE_LABEL[v])
    if not lab:
        raise FormatError(p, "holds no pairs", "pass a LiRE label file")
    return ForeignLabels(np.array(s1), np.array(s2), np.array(lab), seg_len, fmt, [str(p)])


def _read_np(p: Path, fmt: str, length) -> ForeignLabels:
    try:
        obj = np.load(p, allow_pickle=False)
    except ValueError as e:
        raise FormatError(p, f"cannot be read without unpickling ({e})",
                          "save plain numeric arrays (np.savez)") from None
    except OSError as e:
        raise FormatError(p, f"is not a .npy/.npz file ({e})", "pass an .npz or .npy") from None
    if isinstance(obj, np.ndarray):
        a = _numeric(obj, p, "the array", 2)
        if a.shape[1] != 3:
            raise FormatError(p, f"holds shape {a.shape}, expected (N, 3) rows i1, i2, label",
                              "save np.stack([i1, i2, label], 1)")
        seg_len = _need_length(length, p, ".npy holds only the pairs")
        return ForeignLabels(_indices(a[:, 0], p, "i1"), _indices(a[:, 1], p, "i2"),
                             _labels_012(a[:, 2], p), seg_len, fmt, [str(p)])
    with obj:
        missing = [k for k in ("indices_1", "indices_2", "label") if k not in obj.files]
        if missing:
            raise FormatError(p, f"has no {', '.join(missing)} (holds {', '.join(obj.files)})",
                              "save indices_1, indices_2, label and segment_length")
        try:
            i1 = _indices(obj["indices_1"], p, "indices_1")
            i2 = _indices(obj["indices_2"], p, "indices_2")
            lab = _labels_012(_numeric(obj["label"], p, "label"), p)
            seg = int(np.asarray(obj["segment_length"]).reshape(())) if "segment_length" in \
                obj.files else None
        except ValueError as e:  # object arrays: would need unpickling
            raise FormatError(p, f"cannot be read without unpickling ({e})",
                              "save plain numeric arrays (np.savez)") from None
    if seg is not None and length is not None and seg != int(length):
        raise FormatError(p, f"records segment length {seg}, not --segment-length {length}",
                          "drop --segment-length")
    seg_len = seg if seg is not None else _need_length(length, p, "no 'segment_length' array")
    return ForeignLabels(i1, i2, lab, seg_len, fmt, [str(p)])


# ---- writing ----------------------------------------------------------------------------------

def default_uuid(fl: ForeignLabels) -> str:
    """A uuid derived from the content, so the same labels give the same file names."""
    h = hashlib.sha256()
    for a in (fl.start_1, fl.start_2, fl.label):
        h.update(np.ascontiguousarray(a, np.int64).tobytes())
    h.update(str(fl.length).encode())
    return str(uuid_mod.UUID(bytes=h.digest()[:16], version=4))


def output_files(fl: ForeignLabels, out: str | os.PathLike, fmt: str) -> list[Path]:
    """The files :func:`write_foreign` writes for ``fmt`` under / at ``out``."""
    out = Path(out)
    n, L = len(fl), fl.length
    if fmt in ("uni-rlhf", "uni-rlhf-fake"):
        dom, env = fl.meta.get("domain") or "d4rl", fl.meta.get("env") or "unknown"
        uid = fl.meta.get("uuid") or default_uuid(fl)
        tail = f"_domain_{dom}_env_{env}_num_{n}_len_{L}_{uid}.pkl"
        first = "fake_label" if fmt == "uni-rlhf-fake" else "human_label"
        return [out / f"{r}{tail}" for r in (first, "indices_1", "indices_2")]
    if fmt == "pt":
        return [out / "label_human", out / f"indices_num{n}", out / f"indices_2_num{n}"]
    return [out]


def write_foreign(fl: ForeignLabels, out: str | os.PathLike, fmt: str,
                  force: bool = False) -> list[Path]:
    """Write ``fl`` in layout ``fmt`` (a folder for uni-rlhf / pt, a file otherwise)."""
    if fmt not in FORMATS:
        raise FormatError(None, f"unknown label format '{fmt}'", f"use one of {', '.join(FORMATS)}")
    fl.check()
    files = output_files(fl, out, fmt)
    for f in files:
        if f.exists() and not force:
            raise FormatError(f, "already exists", "pass --force to overwrite it or choose "
                              "another -o")
    if fmt in ("uni-rlhf", "uni-rlhf-fake", "pt"):
        Path(out).mkdir(parents=True, exist_ok=True)
    if fmt == "uni-rlhf":
        objs = [fl.label.astype(np.int64), fl.start_1.astype(np.int64),
                fl.start_2.astype(np.int64)]
    elif fmt == "uni-rlhf-fake":
        two = np.zeros((len(fl), 2), np.float64)
        two[fl.label == 0] = (1.0, 0.0)
        two[fl.label == 1] = (0.0, 1.0)
        two[fl.label == -1] = (0.5, 0.5)
        objs = [two, fl.start_1.astype(np.int32), fl.start_2.astype(np.int32)]
    elif fmt == "pt":
        objs = [[int(v) for v in fl.label], fl.start_1.astype(np.int32),
                fl.start_2.astype(np.int32)]
    if fmt in ("uni-rlhf", "uni-rlhf-fake", "pt"):
        _check_int32(fl, fmt, files[0])
        for f, o in zip(files, objs):
            with atomic_path(f) as tmp:
                with open(tmp, "wb") as fh:
                    pickle.dump(o, fh, protocol=4)
        return files
    if fmt == "lire":
        inv = {0: 1, -1: 2, 1: 3}
        lines = [f"{a} {b} {inv[int(v)]}" for a, b, v in zip(fl.start_1, fl.start_2, fl.label)]
        with atomic_path(files[0]) as tmp:
            Path(tmp).write_text("\n".join(lines) + "\n")
        return files
    # npz
    with atomic_path(files[0]) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, indices_1=fl.start_1, indices_2=fl.start_2,
                     label=fl.label.astype(np.int64), segment_length=np.int64(fl.length))
    return files


def _check_int32(fl: ForeignLabels, fmt: str, where) -> None:
    if fmt != "uni-rlhf" and len(fl) and max(fl.start_1.max(), fl.start_2.max()) > 2**31 - 1:
        raise FormatError(where, f"indices exceed the int32 of the {fmt} layout",
                          "export as uni-rlhf or npz")


# ---- index spaces -----------------------------------------------------------------------------

def qlearning_rows(timeouts: np.ndarray) -> np.ndarray:
    """Dataset row of each row of ``d4rl.qlearning_dataset``: every row but timeout rows and the
    last one (D4RL's loop runs over ``range(N - 1)`` and skips ``timeouts[i]``)."""
    keep = ~np.asarray(timeouts, bool).copy()
    if keep.size:
        keep[-1] = False
    return np.flatnonzero(keep)


def _space_rows(ds, index: str) -> np.ndarray:
    if index not in INDEX_SPACES:
        raise FormatError(None, f"unknown index space '{index}'", "use qlearning or rows")
    return qlearning_rows(ds.timeouts) if index == "qlearning" else np.arange(len(ds))


def _segment_ok(start_row: np.ndarray, length: int, ds) -> np.ndarray:
    """Rows [s, s + length) lie in one episode of ``ds``."""
    ends = ds.episode_ends
    s = np.asarray(start_row, np.int64)
    e = s + length - 1
    inside = (s >= 0) & (e < len(ds))
    ep_s = np.searchsorted(ends, s, side="right")
    ep_e = np.searchsorted(ends, np.minimum(e, len(ds) - 1), side="right")
    return inside & (ep_s == ep_e)


def to_rows(fl: ForeignLabels, ds, index: str = "qlearning"):
    """Map ``fl`` onto dataset rows: ``(row_1, row_2, keep)``; ``keep`` is False for pairs with a
    segment that crosses an episode end. Indices outside the index space raise FormatError."""
    space = _space_rows(ds, index)
    L = fl.length
    where = fl.files[0] if fl.files else None
    lo = min(int(fl.start_1.min()), int(fl.start_2.min())) if len(fl) else 0
    hi = max(int(fl.start_1.max()), int(fl.start_2.max())) if len(fl) else 0
    if lo < 0 or hi >= space.shape[0]:
        raise FormatError(where, f"indices run from {lo} to {hi}, but the dataset has "
                          f"{space.shape[0]} {'qlearning_dataset ' if index == 'qlearning' else ''}"
                          "rows", "pass the dataset these labels were made on (or --index rows "
                          "if they count the file's own rows)")
    keep = np.ones(len(fl), bool)
    rows = []
    for st in (fl.start_1, fl.start_2):
        last = st + L - 1
        ok = last < space.shape[0]
        r0 = space[st]
        r1 = space[np.minimum(last, space.shape[0] - 1)]
        ok &= (r1 - r0 == L - 1) & _segment_ok(r0, L, ds)  # contiguous rows, one episode
        keep &= ok
        rows.append(r0)
    return rows[0], rows[1], keep


def from_rows(row: np.ndarray, length: np.ndarray, ds, index: str = "qlearning"):
    """Dataset rows -> foreign indices: ``(index, ok)``; ``ok`` False where a segment includes a
    row the index space lacks (a timeout row of qlearning_dataset)."""
    n = len(ds)
    if index == "rows":
        return np.asarray(row, np.int64), np.ones(len(row), bool)
    space = _space_rows(ds, index)
    keep = np.zeros(n, bool)
    keep[space] = True
    ck = np.concatenate([[0], np.cumsum(keep)])
    row = np.asarray(row, np.int64)
    length = np.asarray(length, np.int64)
    end = np.minimum(row + length, n)
    ok = (row + length <= n) & (ck[end] - ck[row] == length)
    return ck[row].astype(np.int64), ok


# ---- conversion to and from oprl labels -------------------------------------------------------

def teacher_string(fl: ForeignLabels) -> str:
    """Who answered, as recorded in the oprl labels: the layout and its set's names."""
    if fl.fmt in ("uni-rlhf", "uni-rlhf-fake"):
        role = "fake_label" if fl.fmt == "uni-rlhf-fake" else "human_label"
        m = fl.meta
        return f"{fl.fmt}:{role} domain={m.get('domain')} env={m.get('env')} uuid={m.get('uuid')}"
    return {"pt": "pt:label_human", "lire": "lire", "npz": "npz"}[fl.fmt]


def parse_teacher(teacher: str) -> dict:
    """``domain`` / ``env`` / ``uuid`` recorded by :func:`teacher_string`, if any."""
    out = {}
    for tok in teacher.split()[1:]:
        if "=" in tok:
            k, v = tok.split("=", 1)
            if k in ("domain", "env", "uuid") and v != "None":
                out[k] = v
    return out


def to_labels(fl: ForeignLabels, ds, dataset: str, dataset_sha256: str,
              index: str = "qlearning", time: float | None = None):
    """An oprl :class:`Labels` of ``fl`` on ``ds`` and the number of pairs refused."""
    r1, r2, keep = to_rows(fl, ds, index)
    lab = np.where(fl.label == 0, LABEL_A, np.where(fl.label == 1, LABEL_B, LABEL_EQUAL))
    n = int(keep.sum())
    if time is None:
        time = max(os.path.getmtime(f) for f in fl.files) if fl.files else 0.0
    labels = Labels(dataset, dataset_sha256, None, r1[keep], r2[keep],
                    np.full(n, fl.length, np.int64), np.full(n, -1, np.int64),
                    lab[keep].astype(np.int8), [teacher_string(fl)] * n, np.full(n, float(time)))
    return labels, int((~keep).sum())


def from_labels(labels, ds, fmt: str, index: str = "qlearning",
                meta: dict | None = None) -> tuple[ForeignLabels, dict]:
    """``labels`` as a :class:`ForeignLabels` for layout ``fmt``, and counts of pairs left out
    (``skipped``: no preference; ``unmappable``: a segment includes a dropped timeout row)."""
    src = labels.source or None
    use = labels.label != LABEL_SKIP
    lengths = np.unique(labels.length[use])
    if lengths.size > 1:
        raise FormatError(src, f"holds snippets of {lengths.size} lengths "
                          f"({', '.join(map(str, lengths[:5].tolist()))}), but {fmt} files have "
                          "one segment length", "export labels of one length")
    if lengths.size == 0:
        raise FormatError(src, "holds no answered pair (all skipped or empty)",
                          "label some pairs first")
    L = int(lengths[0])
    i1, ok1 = from_rows(labels.start_a, labels.length, ds, index)
    i2, ok2 = from_rows(labels.start_b, labels.length, ds, index)
    ok = ok1 & ok2
    sel = use & ok
    lab = labels.label[sel]
    val = np.where(lab == LABEL_A, 0, np.where(lab == LABEL_B, 1, -1))
    assert np.isin(lab, [LABEL_A, LABEL_B, LABEL_EQUAL]).all()
    m = {k: v for k, v in (meta or {}).items() if v is not None}
    if fmt in ("uni-rlhf", "uni-rlhf-fake"):
        recorded = {}
        teachers = {labels.teacher[i] for i in np.flatnonzero(sel)}
        if len(teachers) == 1:
            recorded = parse_teacher(next(iter(teachers)))
        for k, v in recorded.items():
            m.setdefault(k, v)
    fl = ForeignLabels(i1[sel], i2[sel], val, L, fmt, [], m)
    return fl, {"skipped": int((~use).sum()), "unmappable": int((use & ~ok).sum())}
