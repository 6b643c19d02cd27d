"""The `labels` kind: answered preference queries, self-contained.

Every label names both snippets by absolute dataset rows and carries the dataset's SHA-256, so
fitting a reward needs only the dataset and the labels. Files are rewritten atomically (temporary
file, fsync, rename) on every append, so a crash leaves the previous complete file.
See ``formats/labels.md``.
"""

from __future__ import annotations

import datetime as _dt
import os
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from oprl_cli.errors import FormatError
from oprl_cli.formats.common import (Provenance, atomic_path, json_attr, open_kind, read_array,
                                     read_provenance, str_attr, write_attrs)
from oprl_cli.formats.schema import Attr, Field, Schema

LABEL_A, LABEL_B, LABEL_EQUAL, LABEL_SKIP = 0, 1, 2, -1
LABEL_NAMES = {LABEL_A: "A", LABEL_B: "B", LABEL_EQUAL: "equal", LABEL_SKIP: "skipped"}
LABEL_NOT_GOLD = -2  # `gold` of a row that was not a gold-check pair
_GOLD_VALUES = (LABEL_A, LABEL_B, LABEL_EQUAL, LABEL_NOT_GOLD)

SCHEMA = Schema(
    kind="labels",
    version=2,
    fields=(
        Field("start_a", "int64", "(N,)", "absolute dataset row of snippet A's first step"),
        Field("start_b", "int64", "(N,)", "absolute dataset row of snippet B's first step"),
        Field("length", "int64", "(N,)", "steps per snippet"),
        Field("pair_index", "int64", "(N,)", "index into the pool's `pairs` (`pool_sha256`), "
              "-1 when the pair did not come from that pool"),
        Field("label", "int8", "(N,)", "0 = A better, 1 = B better, 2 = equally good, "
              "-1 = skipped (no preference given; ignored by fitting)"),
        Field("teacher", "str", "(N,)", "who answered, e.g. `oracle:gt beta=inf gamma=1 "
              "mistake=0` or `human:<user>`"),
        Field("time", "float64", "(N,)", "when the answer was given, Unix seconds"),
        Field("annotator", "str", "(N,)", "who answered, a plain name (`alice`, `oracle-3`); "
              "a version-1 file reads with the row's `teacher`", required=False),
        Field("watch_s", "float64", "(N,)", "seconds from the pair being shown to the answer "
              "(NaN = unknown; a version-1 file reads as NaN)", required=False),
        Field("gold", "int8", "(N,)", "for a gold-check pair (`--gold`), the gold answer "
              "(0 A, 1 B, 2 equal); -2 otherwise (and in a version-1 file)", required=False),
    ),
    attrs=(
        Attr("dataset", "str", "the dataset's path or Minari id"),
        Attr("dataset_sha256", "str", "SHA-256 of the dataset's data file; fitting refuses "
             "other datasets"),
        Attr("pool_sha256", "str", "SHA-256 of the pool `pair_index` refers to (absent when "
             "the labels come from several pools or none)", required=False),
        Attr("history", "json", "list of writes: `{command, created, added}` per append",
             required=False),
    ),
)


@dataclass
class Labels:
    dataset: str
    dataset_sha256: str
    pool_sha256: str | None
    start_a: np.ndarray  # (N,) int64
    start_b: np.ndarray
    length: np.ndarray
    pair_index: np.ndarray  # (N,) int64, -1 if not from the pool
    label: np.ndarray  # (N,) int8
    teacher: list[str]
    time: np.ndarray  # (N,) float64
    history: list = field(default_factory=list)
    source: str = ""
    # schema v2; None fills the defaults (annotator = teacher, watch_s NaN, gold not-gold)
    annotator: list[str] | None = None
    watch_s: np.ndarray | None = None  # (N,) float64, NaN = unknown
    gold: np.ndarray | None = None  # (N,) int8, LABEL_NOT_GOLD unless a gold-check pair

    def __post_init__(self):
        for k in ("start_a", "start_b", "length", "pair_index"):
            setattr(self, k, np.asarray(getattr(self, k), np.int64).reshape(-1))
        self.label = np.asarray(self.label, np.int8).reshape(-1)
        self.time = np.asarray(self.time, np.float64).reshape(-1)
        self.teacher = [str(t) for t in self.teacher]
        n = self.label.shape[0]
        self.annotator = (list(self.teacher) if self.annotator is None
                          else [str(a) for a in self.annotator])
        self.watch_s = (np.full(n, np.nan) if self.watch_s is None
                        else np.asarray(self.watch_s, np.float64).reshape(-1))
        self.gold = (np.full(n, LABEL_NOT_GOLD, np.int8) if self.gold is None
                     else np.asarray(self.gold, np.int8).reshape(-1))
        if self.pool_sha256 == "":
            self.pool_sha256 = None

    def __len__(self) -> int:
        return int(self.label.shape[0])

    @classmethod
    def empty(cls, dataset: str, dataset_sha256: str, pool_sha256: str | None = None):
        z = np.zeros(0, np.int64)
        return cls(dataset, dataset_sha256, pool_sha256, z, z, z, z, np.zeros(0, np.int8), [],
                   np.zeros(0))

    def counts(self) -> dict[str, int]:
        return {name: int((self.label == v).sum()) for v, name in LABEL_NAMES.items()}

    def check(self, path: str | None = None) -> None:
        where = path or self.source or None
        N = len(self)
        for k in ("start_a", "start_b", "length", "pair_index", "time", "watch_s", "gold"):
            if getattr(self, k).shape[0] != N:
                raise FormatError(where, f"'{k}' has a different length from 'label'",
                                  "the labels file is inconsistent; re-create it")
        for k in ("teacher", "annotator"):
            if len(getattr(self, k)) != N:
                raise FormatError(where, f"'{k}' has a different length from 'label'",
                                  "the labels file is inconsistent; re-create it")
        if N and not np.isin(self.gold, _GOLD_VALUES).all():
            bad = sorted(set(self.gold.tolist()) - set(_GOLD_VALUES))
            raise FormatError(where, f"unknown gold values {bad}",
                              "gold must be 0 (A), 1 (B), 2 (equal) or -2 (not a gold pair)")
        if N and (np.isinf(self.watch_s).any() or (self.watch_s < 0).any()):
            raise FormatError(where, "'watch_s' has negative or infinite values",
                              "seconds watched are >= 0, or NaN when unknown")
        if N and not np.isin(self.label, list(LABEL_NAMES)).all():
            bad = sorted(set(self.label.tolist()) - set(LABEL_NAMES))
            raise FormatError(where, f"unknown label values {bad}",
                              "labels must be 0 (A), 1 (B), 2 (equal) or -1 (skipped)")
        if N and (self.length.min() < 1 or min(self.start_a.min(), self.start_b.min()) < 0):
            raise FormatError(where, "negative start or non-positive length",
                              "the labels file is damaged; re-create it")


def _write(labels: Labels, path: str | os.PathLike, prov: Provenance) -> Path:
    labels.check(str(path))
    attrs = {"dataset": str(labels.dataset), "dataset_sha256": labels.dataset_sha256,
             "history": labels.history}
    if labels.pool_sha256:
        attrs["pool_sha256"] = labels.pool_sha256
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as h5:
            write_attrs(h5, prov.attrs(SCHEMA.kind, SCHEMA.version))
            write_attrs(h5, attrs)
            for k in ("start_a", "start_b", "length", "pair_index"):
                h5.create_dataset(k, data=getattr(labels, k).astype(np.int64))
            h5.create_dataset("label", data=labels.label.astype(np.int8))
            h5.create_dataset("teacher", data=np.array(labels.teacher, dtype=object),
                              dtype=h5py.string_dtype())
            h5.create_dataset("time", data=labels.time.astype(np.float64))
            h5.create_dataset("annotator", data=np.array(labels.annotator, dtype=object),
                              dtype=h5py.string_dtype())
            h5.create_dataset("watch_s", data=labels.watch_s.astype(np.float64))
            h5.create_dataset("gold", data=labels.gold.astype(np.int8))
            h5.flush()
        with open(tmp, "rb+") as f:  # durable before the rename makes it visible
            os.fsync(f.fileno())
    labels.source = str(path)
    return Path(path)


def _history_entry(prov: Provenance, added: int) -> dict:
    return {"command": prov.command, "added": int(added),
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}


def write_labels(labels: Labels, path: str | os.PathLike, prov: Provenance) -> Path:
    """Write ``labels`` atomically (temporary file + fsync + rename); returns the path."""
    if not labels.history:
        labels.history = [_history_entry(prov, len(labels))]
    return _write(labels, path, prov)


def _strings(h5, name: str) -> list[str]:
    return [t.decode() if isinstance(t, bytes) else str(t) for t in h5[name][()]]


def read_labels(path: str | os.PathLike) -> Labels:
    """Read and validate a labels file; an empty file reads as zero labels.

    A schema-version-1 file (no `annotator`, `watch_s`, `gold`) reads with the defaults:
    annotator = teacher, watch_s NaN, gold -2 (not a gold pair).
    """
    p = str(path)
    with open_kind(path, SCHEMA) as (h5, _):
        teacher = _strings(h5, "teacher")
        annotator = _strings(h5, "annotator") if "annotator" in h5 else None
        # NaN is a legal "unknown" here, so not read_array (which rejects non-finite floats)
        watch_s = h5["watch_s"][()].astype(np.float64) if "watch_s" in h5 else None
        gold = read_array(h5, "gold", p, np.int8) if "gold" in h5 else None
        lab = Labels(
            dataset=str_attr(h5, "dataset"), dataset_sha256=str_attr(h5, "dataset_sha256"),
            pool_sha256=str_attr(h5, "pool_sha256"),
            start_a=read_array(h5, "start_a", p, np.int64),
            start_b=read_array(h5, "start_b", p, np.int64),
            length=read_array(h5, "length", p, np.int64),
            pair_index=read_array(h5, "pair_index", p, np.int64),
            label=read_array(h5, "label", p, np.int8),
            teacher=teacher,
            time=read_array(h5, "time", p, np.float64),
            history=json_attr(h5, "history", []) or [],
            source=p,
            annotator=annotator, watch_s=watch_s, gold=gold,
        )
    lab.check(p)
    return lab


def take_labels(lab: Labels, idx) -> Labels:
    """The rows ``idx`` (indices or a boolean mask) of ``lab``, every field kept."""
    idx = np.arange(len(lab))[idx]
    return Labels(lab.dataset, lab.dataset_sha256, lab.pool_sha256, lab.start_a[idx],
                  lab.start_b[idx], lab.length[idx], lab.pair_index[idx], lab.label[idx],
                  [lab.teacher[i] for i in idx], lab.time[idx], list(lab.history), lab.source,
                  annotator=[lab.annotator[i] for i in idx], watch_s=lab.watch_s[idx],
                  gold=lab.gold[idx])


def concat_labels(old: Labels, new: Labels, path: str | None = None) -> Labels:
    """``old`` followed by ``new``; both must be for the same dataset."""
    if old.dataset_sha256 != new.dataset_sha256:
        raise FormatError(path, f"holds labels for another dataset ({old.dataset}, SHA-256 "
                          f"{old.dataset_sha256[:12]}...) than the new ones ({new.dataset}, "
                          f"{new.dataset_sha256[:12]}...)", "write to a new labels file")
    pool = old.pool_sha256 if old.pool_sha256 == new.pool_sha256 or len(old) == 0 else None
    if len(old) == 0:
        pool = new.pool_sha256
    pi_old, pi_new = old.pair_index, new.pair_index
    if pool is None:  # several pools: pair indices would be ambiguous, rows stay authoritative
        pi_old = np.full_like(pi_old, -1)
        pi_new = np.full_like(pi_new, -1)
    return Labels(
        dataset=old.dataset, dataset_sha256=old.dataset_sha256, pool_sha256=pool,
        start_a=np.concatenate([old.start_a, new.start_a]),
        start_b=np.concatenate([old.start_b, new.start_b]),
        length=np.concatenate([old.length, new.length]),
        pair_index=np.concatenate([pi_old, pi_new]),
        label=np.concatenate([old.label, new.label]),
        teacher=old.teacher + new.teacher,
        time=np.concatenate([old.time, new.time]),
        history=list(old.history),
        annotator=old.annotator + new.annotator,
        watch_s=np.concatenate([old.watch_s, new.watch_s]),
        gold=np.concatenate([old.gold, new.gold]),
    )


def append_labels(path: str | os.PathLike, new: Labels, prov: Provenance) -> Path:
    """Append ``new`` to the labels file at ``path`` (created when missing).

    Reads the file, concatenates and rewrites it atomically, so a crash at any moment leaves
    either the old or the new complete file. The provenance inputs of earlier writes are kept.
    """
    p = Path(path)
    if p.exists():
        old = read_labels(p)
        with open_kind(p, SCHEMA) as (h5, _):
            old_inputs = read_provenance(h5).get("inputs") or {}
        merged = concat_labels(old, new, str(p))
        if isinstance(old_inputs, dict):
            prov = Provenance({**old_inputs, **prov.inputs}, prov.seed, prov.command)
    else:
        merged = concat_labels(Labels.empty(new.dataset, new.dataset_sha256), new, str(p))
    merged.history = list(merged.history) + [_history_entry(prov, len(new))]
    return _write(merged, p, prov)
