"""The `dataset` kind: offline trajectories, read from Minari, D4RL-style or oprl HDF5.

The in-memory :class:`~oprl_cli.formats.dataset_type.Dataset` and the schema live in
:mod:`oprl_cli.formats.dataset_type`; the readers of whole files in
:mod:`~oprl_cli.formats.hdf5_dataset` (oprl and D4RL HDF5) and :mod:`~oprl_cli.formats.minari`;
this module dispatches to them, reads any of them in chunks and writes.

Sources read by :func:`read_dataset`:

* a Minari dataset: a folder holding ``data/metadata.json`` and ``data/main_data.hdf5`` (or that
  ``data`` folder itself), or a dataset id such as ``oprl/maze2d-umaze-v0`` looked up under the
  local Minari root (``$MINARI_DATASETS_PATH``, default ``~/.minari/datasets``);
* a D4RL-style flat HDF5 file (``observations``, ``actions``, ``rewards``, ``terminals``,
  ``timeouts``, optional ``next_observations`` and ``infos/*``);
* oprl's own episodic HDF5 (root attribute ``kind = dataset``).

:func:`write_dataset` writes a Minari folder (default) or oprl HDF5, atomically; an output
named by Minari id (``myns/name-v0``, :func:`minari_id_output`) lands in the local root.

Datasets larger than memory: :func:`open_dataset` gives a :class:`DatasetReader` that reads
row ranges from the open file after building only the episode index;
:func:`write_with_rewards` and :func:`write_hdf5_chunks` write without holding the dataset.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from pathlib import Path

import h5py
import numpy as np

from oprl_cli.errors import FormatError
from oprl_cli.formats.common import (Provenance, atomic_path, json_attr, jsonable, open_h5,
                                     read_provenance, sha256_file, str_attr, write_attrs)
from oprl_cli.formats.dataset_type import CHUNK_ROWS, Dataset, FIELDS, MINARI_META_ATTR, SCHEMA
from oprl_cli.formats.hdf5_dataset import need_field, read_d4rl, read_oprl, read_oprl_meta
from oprl_cli.formats.minari import (copy_minari_with_rewards, meta_from_minari, minari_obs_rows,
                                     read_minari, write_minari)
from oprl_cli.formats.schema import validate
from oprl_cli.formats.sources import dataset_hash_path, resolve_source


def dataset_sha256(src: str | os.PathLike) -> str:
    return sha256_file(dataset_hash_path(src))


def read_dataset(src: str | os.PathLike) -> Dataset:
    fmt, p = resolve_source(src)
    if fmt == "minari":
        ds = read_minari(p, str(src))
    else:
        with open_h5(p) as h5:
            kind = h5.attrs.get("kind")
            kind = kind.decode() if isinstance(kind, bytes) else kind
            if kind is None:
                ds = read_d4rl(h5, str(p))
            elif kind == "dataset":
                ds = read_oprl(h5, str(p))
            else:
                raise FormatError(p, f"is an oprl '{kind}' file, not a dataset",
                                  "pass a dataset (Minari folder or id, D4RL or oprl HDF5)")
    ds.source = str(src)
    return ds


def open_dataset(src: str | os.PathLike) -> "DatasetReader":
    """A :class:`DatasetReader` on ``src`` (path or Minari id); use it as a context manager."""
    return DatasetReader(src)


class DatasetReader:
    """Read-only access to a dataset by row ranges, without loading it whole.

    Rows, dtypes and episode conventions are those of :func:`read_dataset` (the tests check that
    ``read(0, len)`` equals it), but arrays come ``read(start, stop)`` at a time, sliced out of
    the open HDF5 file. Opening builds only the episode index (episode ends and whether each
    ended in a terminal state: a few bytes per step at most, never an observation), so pool,
    relabel and export run over datasets larger than memory.

    Sources: oprl HDF5, D4RL-style HDF5, and Minari folders in the hdf5 backend. Minari's arrow
    and parquet backends are read whole through Minari (:func:`read_dataset`) and then served
    from memory.
    """

    def __init__(self, src: str | os.PathLike):
        self.source = str(src)
        fmt, self.path = resolve_source(src)
        self._h5 = None
        self._mem: Dataset | None = None
        self.provenance: dict = {}
        if fmt == "minari":
            md = self._minari_md()
            if md.get("data_format", "hdf5") != "hdf5":
                self._from_memory(read_dataset(src))
                return
            self._h5 = open_h5(self.path / "main_data.hdf5")
            self._where = str(self.path / "main_data.hdf5")
            try:
                self._open_minari(md)
            except BaseException:
                self.close()
                raise
            return
        self._h5 = open_h5(self.path)
        self._where = str(self.path)
        try:
            kind = str_attr(self._h5, "kind")
            if kind is None:
                self._open_d4rl()
            elif kind == "dataset":
                self._open_oprl()
            else:
                raise FormatError(self.path, f"is an oprl '{kind}' file, not a dataset",
                                  "pass a dataset (Minari folder or id, D4RL or oprl HDF5)")
        except BaseException:
            self.close()
            raise

    # ---- context / structure -------------------------------------------------------------
    def __enter__(self) -> "DatasetReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._h5 is not None:
            self._h5.close()
            self._h5 = None

    def __len__(self) -> int:
        return self._T

    @property
    def episode_ends(self) -> np.ndarray:
        return self._ends

    @property
    def episode_starts(self) -> np.ndarray:
        return np.concatenate([[0], self._ends[:-1]]).astype(np.int64)

    @property
    def num_episodes(self) -> int:
        return int(self._ends.shape[0])

    @property
    def discrete(self) -> bool:
        return self._discrete

    @property
    def act_dim(self) -> int:
        if self._discrete:
            return int((self.meta.get("action_space") or {}).get("n") or self._n_actions)
        return self._act_dim

    @property
    def source_format(self) -> str:
        """"minari", "hdf5" (oprl) or "d4rl", as :attr:`Dataset.source_format`."""
        return self.fmt

    @property
    def infos_keys(self) -> list[str]:
        return list(self._info_keys)

    def load(self) -> Dataset:
        """The whole dataset in memory (what :func:`read_dataset` returns)."""
        if self._mem is not None:
            return self._mem
        return read_dataset(self.source)

    def chunks(self, fields=FIELDS, chunk: int = CHUNK_ROWS):
        """``(start, stop, arrays)`` for consecutive row ranges of ``chunk`` rows."""
        for i in range(0, self._T, chunk):
            j = min(i + chunk, self._T)
            yield i, j, self.read(i, j, fields)

    def read(self, start: int, stop: int, fields=FIELDS) -> dict[str, np.ndarray]:
        """Rows ``[start, stop)`` of ``fields`` (see :data:`FIELDS`; infos as ``infos/<key>``)."""
        start, stop = max(0, int(start)), min(self._T, int(stop))
        stop = max(stop, start)
        if self._mem is not None:
            return self._mem.read(start, stop, fields)
        for f in fields:
            if f not in FIELDS and not (f.startswith("infos/") and f[6:] in self._info_keys):
                raise KeyError(f"{self.source}: no field {f!r}")
        out = self._read_minari_rows(start, stop, fields) if self.fmt == "minari" else \
            self._read_flat_rows(start, stop, fields)
        for f, v in out.items():
            if f in ("observations", "next_observations", "rewards") and v.size and \
                    not np.isfinite(v).all():
                bad = int((~np.isfinite(v)).sum())
                raise FormatError(self._where, f"'{f}' has {bad} NaN or infinite values in rows "
                                  f"{start}-{stop}", "clean the data or relabel with "
                                  "`oprl relabel`" if f == "rewards" else
                                  "clean the data or re-create the file")
        return out

    # ---- boundary flags (shared) ----------------------------------------------------------
    def _flags(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        """terminals, timeouts of rows [start, stop): set only on each episode's last row."""
        term = np.zeros(stop - start, bool)
        tout = np.zeros(stop - start, bool)
        a = np.searchsorted(self._ends, start + 1, side="left")
        b = np.searchsorted(self._ends, stop, side="right")
        last = self._ends[a:b] - 1 - start
        term[last] = self._ep_term[a:b]
        tout[last] = ~self._ep_term[a:b]
        return term, tout

    def _set_index(self, ends: np.ndarray, ep_term: np.ndarray) -> None:
        self._ends = np.asarray(ends, np.int64)
        self._ep_term = np.asarray(ep_term, bool)
        self._T = int(self._ends[-1]) if self._ends.size else 0

    def _from_memory(self, ds: Dataset) -> None:
        self._mem = ds
        self.fmt = ds.source_format
        self.meta = ds.meta
        self.provenance = ds.provenance
        ends = ds.episode_ends
        self._set_index(ends, ds.terminals[ends - 1] if ends.size else np.zeros(0, bool))
        self.obs_dim = ds.obs_dim
        self._discrete = ds.discrete
        self._act_dim = 0 if ds.discrete else ds.act_dim
        self._n_actions = ds.act_dim if ds.discrete else 0
        self._info_keys = list(ds.infos)

    # ---- oprl and D4RL flat files -----------------------------------------------------------
    def _flat_flags_index(self, term_name: str | None, tout_name: str | None) -> None:
        """Episode index of a flat file from its terminals / timeouts (read in chunks)."""
        h5, T = self._h5, self._T
        ends_l, term_l = [], []
        for i in range(0, T, CHUNK_ROWS * 16):
            j = min(i + CHUNK_ROWS * 16, T)
            te = h5[term_name][i:j].astype(bool).reshape(-1) if term_name else np.zeros(j - i, bool)
            to = h5[tout_name][i:j].astype(bool).reshape(-1) if tout_name else np.zeros(j - i, bool)
            if te.shape[0] != j - i or to.shape[0] != j - i:
                raise FormatError(self._where, "terminals/timeouts differ in length from rewards",
                                  "the file is inconsistent")
            e = np.flatnonzero(te | to)
            ends_l.append(e + i + 1)
            term_l.append(te[e])
        ends = np.concatenate(ends_l) if ends_l else np.zeros(0, np.int64)
        ep_term = np.concatenate(term_l) if term_l else np.zeros(0, bool)
        if T and (ends.size == 0 or ends[-1] != T):  # the data simply stops: mark the cut
            ends = np.concatenate([ends, [T]])
            ep_term = np.concatenate([ep_term, [False]])
        self._set_index(ends, ep_term)

    def _open_oprl(self) -> None:
        h5 = self._h5
        validate(h5, SCHEMA, self._where)
        self.fmt = "hdf5"
        self.meta = json_attr(h5, "meta", {}) or {}
        self.provenance = read_provenance(h5)
        T = int(h5["rewards"].shape[0])
        for name in ("observations", "next_observations", "actions", "terminals", "timeouts"):
            if h5[name].shape[0] != T:
                raise FormatError(self._where, f"'{name}' has {h5[name].shape[0]} rows but "
                                  f"'rewards' has {T}", "all per-step arrays must have one row "
                                  "per transition")
        if h5["next_observations"].shape != h5["observations"].shape:
            raise FormatError(self._where, "next_observations and observations differ in shape",
                              "re-create the dataset")
        self._T = T
        self._flat_flags_index("terminals", "timeouts")
        starts = h5["episode_starts"][()]
        if not np.array_equal(starts, self.episode_starts):
            raise FormatError(self._where, "episode_starts disagree with terminals/timeouts",
                              "the file is inconsistent; re-create it")
        self.obs_dim = int(h5["observations"].shape[1])
        self._flat_actions(h5["actions"])
        self._info_keys = [k for k, v in h5["infos"].items() if isinstance(v, h5py.Dataset)] \
            if "infos" in h5 else []
        self._obs, self._nxt = "observations", "next_observations"

    def _open_d4rl(self) -> None:
        h5 = self._h5
        for name in ("observations", "actions", "rewards"):
            need_field(h5, name, self._where)
        self.fmt = "d4rl"
        T = int(np.prod(h5["rewards"].shape))
        o, a = h5["observations"], h5["actions"]
        if o.shape[0] != T or a.shape[0] != T:
            raise FormatError(self._where, f"observations ({o.shape[0]}), actions ({a.shape[0]}) "
                              f"and rewards ({T}) differ in length", "the file is inconsistent")
        self._T = T
        self._flat_flags_index("terminals" if "terminals" in h5 else None,
                               "timeouts" if "timeouts" in h5 else None)
        self.obs_dim = int(np.prod(o.shape[1:])) if o.ndim > 1 else 1
        self._flat_actions(a)
        self._obs = "observations"
        self._nxt = "next_observations" if "next_observations" in h5 else None
        self._info_keys = []
        if "infos" in h5 and isinstance(h5["infos"], h5py.Group):
            self._info_keys = [k for k, v in h5["infos"].items() if isinstance(v, h5py.Dataset)
                               and v.shape[:1] == (T,) and v.dtype.kind in "fiub"]
        meta = {"name": Path(self._where).stem, "description": "D4RL-style flat HDF5"}
        md = h5.get("metadata") if "metadata" in h5 else None
        if md is not None and isinstance(md, h5py.Group):
            for k in ("ref_min_score", "ref_max_score"):
                if k in md:
                    meta[k] = float(md[k][()])
        meta["observation_space"] = {"type": "box", "shape": [self.obs_dim]}
        meta["action_space"] = ({"type": "discrete", "n": self._n_actions} if self._discrete
                                else {"type": "box", "shape": [self._act_dim]})
        self.meta = {**meta, **(read_oprl_meta(h5) or {})}  # from `oprl export --format d4rl`

    def _flat_actions(self, a) -> None:
        self._discrete = a.dtype.kind in "iu" and a.ndim == 1
        self._act_dim = 0 if self._discrete else int(np.prod(a.shape[1:]) if a.ndim > 1 else 1)
        self._n_actions = 0
        if self._discrete:  # the number of choices: the largest action + 1, read in chunks
            m = -1
            for i in range(0, self._T, CHUNK_ROWS * 16):
                m = max(m, int(a[i:i + CHUNK_ROWS * 16].max()))
            self._n_actions = m + 1

    def _actions(self, a: np.ndarray) -> np.ndarray:
        if self._discrete:
            return a.astype(np.int64)
        return a.astype(np.float32).reshape(a.shape[0], self._act_dim)

    def _read_flat_rows(self, s: int, e: int, fields) -> dict[str, np.ndarray]:
        h5, out = self._h5, {}
        want_o = "observations" in fields
        want_n = "next_observations" in fields
        if want_n and self._nxt is None:  # D4RL without next_observations: the next row
            o = h5[self._obs][s:min(e + 1, self._T)]
            o = np.asarray(o, np.float32).reshape(o.shape[0], self.obs_dim)
            nxt = np.empty((e - s, o.shape[1]), np.float32)
            nxt[: o.shape[0] - 1] = o[1:]
            if e > s and o.shape[0] == e - s:  # the dataset's last row
                nxt[-1] = o[-1]
            term, tout = self._flags(s, e)
            last = np.flatnonzero(term | tout)
            nxt[last] = o[last]
            out["next_observations"] = nxt
            if want_o:
                out["observations"] = o[: e - s]
        for f in fields:
            if f in out:
                continue
            if f in ("observations", "next_observations"):
                v = h5[self._obs if f == "observations" else self._nxt][s:e]
                out[f] = np.asarray(v, np.float32).reshape(e - s, self.obs_dim)
            elif f == "actions":
                out[f] = self._actions(h5["actions"][s:e])
            elif f == "rewards":
                out[f] = np.asarray(h5["rewards"][s:e], np.float32).reshape(-1)
            elif f in ("terminals", "timeouts"):
                term, tout = self._flags(s, e)
                out["terminals"], out["timeouts"] = term, tout
            else:
                out[f] = h5["infos"][f[6:]][s:e]
        return {f: out[f] for f in fields}

    # ---- Minari (hdf5 backend) -------------------------------------------------------------
    def _minari_md(self) -> dict:
        meta_path = self.path / "metadata.json"
        try:
            return json.loads(meta_path.read_text())
        except (OSError, ValueError) as e:
            raise FormatError(meta_path, f"is not valid JSON ({e})",
                              "re-create the dataset") from e

    def _open_minari(self, md: dict) -> None:
        h5, where = self._h5, self._where
        self.fmt = "minari"
        names = sorted((k for k in h5.keys() if k.startswith("episode_")),
                       key=lambda k: int(k.split("_")[1]))
        if not names:
            raise FormatError(where, "holds no episodes", "re-create the dataset")
        lens = np.zeros(len(names), np.int64)
        ep_term = np.zeros(len(names), bool)
        info_keys: list[str] | None = None
        for i, name in enumerate(names):
            ep = h5[name]
            for need in ("observations", "actions", "rewards", "terminations", "truncations"):
                if need not in ep:
                    raise FormatError(where, f"episode '{name}' has no '{need}'",
                                      "the Minari dataset is damaged; re-create it")
            n = int(ep["rewards"].shape[0])
            lens[i] = n
            if n:
                ep_term[i] = bool(ep["terminations"][n - 1])
            infos = ep["infos"] if "infos" in ep else None
            keys = [k for k, v in infos.items() if isinstance(v, h5py.Dataset)
                    and v.dtype.kind in "fiub" and v.shape[0] >= n] if infos is not None else []
            info_keys = keys if info_keys is None else [k for k in info_keys if k in keys]
        o0 = minari_obs_rows(h5[names[0]]["observations"], 0, 1)
        self._names = [n for n, ln in zip(names, lens) if ln > 0]
        keep = lens > 0
        self._lens = lens[keep]
        self._set_index(np.cumsum(self._lens), ep_term[keep])
        self._info_keys = info_keys or []
        self.obs_dim = int(o0.shape[1])
        a0 = h5[names[0]]["actions"]
        self._discrete = a0.dtype.kind in "iu" and a0.ndim == 1
        self._act_dim = 0 if self._discrete else int(np.prod(a0.shape[1:]) if a0.ndim > 1 else 1)
        self._n_actions = 0
        self.meta = meta_from_minari(md, json_attr(h5, MINARI_META_ATTR, {}) or {})
        self.provenance = read_provenance(h5)
        if self._discrete and not (self.meta.get("action_space") or {}).get("n"):
            self._n_actions = 1 + max(int(h5[n]["actions"][()].max()) for n in self._names)

    def _read_minari_rows(self, s: int, e: int, fields) -> dict[str, np.ndarray]:
        parts: dict[str, list] = {f: [] for f in fields}
        starts = self._ends - self._lens
        k = int(np.searchsorted(self._ends, s, side="right"))
        while k < len(self._names) and starts[k] < e:
            ep = self._h5[self._names[k]]
            a, b = max(s, int(starts[k])) - int(starts[k]), min(e, int(self._ends[k])) - int(starts[k])
            if "observations" in fields or "next_observations" in fields:
                o = minari_obs_rows(ep["observations"], a, b + 1)
                if o.shape[0] != b - a + 1:
                    raise FormatError(self._where, f"episode '{self._names[k]}' has too few "
                                      "observations (expected steps + 1)",
                                      "the Minari dataset is damaged")
            for f in fields:
                if f == "observations":
                    parts[f].append(o[:-1])
                elif f == "next_observations":
                    parts[f].append(o[1:])
                elif f == "actions":
                    parts[f].append(self._actions(ep["actions"][a:b]))
                elif f == "rewards":
                    parts[f].append(np.asarray(ep["rewards"][a:b], np.float32).reshape(-1))
                elif f.startswith("infos/"):
                    parts[f].append(ep["infos"][f[6:]][a:b])
            k += 1
        out = {}
        for f in fields:
            if f in ("terminals", "timeouts"):
                continue
            if parts[f]:
                out[f] = np.concatenate(parts[f])
            else:
                out[f] = self._empty(f)
        if "terminals" in fields or "timeouts" in fields:
            out["terminals"], out["timeouts"] = self._flags(s, e)
        return {f: out[f] for f in fields}

    def _empty(self, f: str) -> np.ndarray:
        if f in ("observations", "next_observations"):
            return np.zeros((0, self.obs_dim), np.float32)
        if f == "actions":
            return np.zeros(0, np.int64) if self._discrete else np.zeros((0, self._act_dim),
                                                                          np.float32)
        return np.zeros(0, np.float32)


def output_format(path: str | os.PathLike, fmt: str | None) -> str:
    """'minari' or 'hdf5' for an output path: explicit ``fmt`` wins, then the suffix."""
    if fmt:
        if fmt not in ("minari", "hdf5"):
            raise FormatError(None, f"unknown dataset format '{fmt}'", "use minari or hdf5")
        return fmt
    return "hdf5" if str(path).endswith((".h5", ".hdf5")) else "minari"


def write_dataset(ds: Dataset, path: str | os.PathLike, prov: Provenance,
                  fmt: str | None = None) -> Path:
    """Write ``ds`` atomically as a Minari folder or oprl HDF5 file; return the path."""
    fmt = output_format(path, fmt)
    path = Path(path)
    if fmt == "hdf5":
        with atomic_path(path) as tmp:
            with h5py.File(tmp, "w") as h5:
                write_attrs(h5, prov.attrs(SCHEMA.kind, SCHEMA.version))
                write_attrs(h5, {"meta": jsonable(ds.meta)})
                h5.create_dataset("observations", data=ds.observations.astype(np.float32))
                h5.create_dataset("next_observations",
                                  data=ds.next_observations.astype(np.float32))
                h5.create_dataset("actions", data=ds.actions)
                h5.create_dataset("rewards", data=ds.rewards.astype(np.float32))
                h5.create_dataset("terminals", data=ds.terminals.astype(bool))
                h5.create_dataset("timeouts", data=ds.timeouts.astype(bool))
                h5.create_dataset("episode_starts", data=ds.episode_starts.astype(np.int64))
                g = h5.create_group("infos")
                for k, v in ds.infos.items():
                    g.create_dataset(k, data=v)
        return path
    write_minari(ds, path, prov)
    return path


def write_with_rewards(rd: DatasetReader, rewards: np.ndarray, meta: dict,
                       path: str | os.PathLike, prov: Provenance, fmt: str | None = None) -> Path:
    """Write ``rd``'s dataset with its rewards and ``meta`` replaced, without loading it.

    Into the input's own format (oprl HDF5 -> oprl HDF5, Minari -> Minari) the input is copied
    to a temporary file and its rewards are rewritten there chunk by chunk (per episode for
    Minari); any input into oprl HDF5 is written chunk by chunk from :meth:`DatasetReader.read`.
    The result is renamed into place at the end (nothing partial is ever left at ``path``).
    Other combinations (a flat file into a Minari folder) go through memory.
    """
    fmt = output_format(path, fmt)
    path = Path(path)
    rewards = np.asarray(rewards, np.float32).reshape(-1)
    if rewards.shape[0] != len(rd):
        raise ValueError(f"{rewards.shape[0]} rewards for {len(rd)} steps")
    if rd._mem is not None or (fmt == "minari" and rd.fmt != "minari"):
        ds = rd.load()
        new = Dataset(ds.observations, ds.actions, rewards, ds.terminals, ds.timeouts,
                      ds.next_observations, ds.infos, dict(meta), source=ds.source,
                      source_format=ds.source_format)
        return write_dataset(new, path, prov, fmt=fmt)
    if fmt == "minari":
        copy_minari_with_rewards(rd, rewards, meta, path, prov)
        return path
    with atomic_path(path) as tmp:
        if rd.fmt == "hdf5":
            shutil.copyfile(rd.path, tmp)
            with h5py.File(tmp, "a") as h5:
                d = h5["rewards"]
                for i in range(0, len(rd), CHUNK_ROWS):
                    d[i:i + CHUNK_ROWS] = rewards[i:i + CHUNK_ROWS]
                write_attrs(h5, prov.attrs(SCHEMA.kind, SCHEMA.version))
                write_attrs(h5, {"meta": jsonable(meta)})
        else:
            _stream_hdf5(rd, rewards, meta, tmp, prov)
    return path


def _stream_hdf5(rd: DatasetReader, rewards: np.ndarray, meta: dict, tmp: Path,
                 prov: Provenance) -> None:
    infos = [f"infos/{k}" for k in rd.infos_keys]
    first = rd.read(0, min(len(rd), 1), ("actions", *infos))
    fields = ("observations", "next_observations", "actions", "terminals", "timeouts", *infos)

    def chunks():
        for i, j, b in rd.chunks(fields):
            b["rewards"] = rewards[i:j]
            yield b

    write_hdf5_chunks(tmp, chunks(), steps=len(rd), obs_dim=rd.obs_dim,
                      actions=(first["actions"].shape[1:], first["actions"].dtype),
                      episode_starts=rd.episode_starts, meta=meta, prov=prov,
                      infos={f[6:]: (first[f].shape[1:], first[f].dtype) for f in infos},
                      atomic=False)


def write_hdf5_chunks(path: str | os.PathLike, chunks, *, steps: int, obs_dim: int,
                      actions: tuple, episode_starts: np.ndarray, meta: dict, prov: Provenance,
                      infos: dict | None = None, atomic: bool = True) -> Path:
    """Write an oprl HDF5 dataset from consecutive chunks, never holding more than one.

    ``chunks`` yields dicts of row blocks (``observations``, ``next_observations``,
    ``actions``, ``rewards``, ``terminals``, ``timeouts``, ``infos/<key>``) covering rows
    ``0..steps`` in order; ``actions`` is ``(trailing shape, dtype)`` and ``infos`` maps each
    info key to its ``(trailing shape, dtype)``. ``episode_starts`` must agree with the
    terminals / timeouts written (it is checked at the end).
    """
    path = Path(path)
    ctx = atomic_path(path) if atomic else contextlib.nullcontext(path)
    T = int(steps)
    with ctx as tmp, h5py.File(tmp, "w") as h5:
        write_attrs(h5, prov.attrs(SCHEMA.kind, SCHEMA.version))
        write_attrs(h5, {"meta": jsonable(meta)})
        out = {
            "observations": h5.create_dataset("observations", (T, obs_dim), np.float32),
            "next_observations": h5.create_dataset("next_observations", (T, obs_dim),
                                                   np.float32),
            "actions": h5.create_dataset("actions", (T, *actions[0]), actions[1]),
            "rewards": h5.create_dataset("rewards", (T,), np.float32),
            "terminals": h5.create_dataset("terminals", (T,), bool),
            "timeouts": h5.create_dataset("timeouts", (T,), bool),
        }
        g = h5.create_group("infos")
        for k, (shape, dtype) in (infos or {}).items():
            out[f"infos/{k}"] = g.create_dataset(k, (T, *shape), dtype)
        starts = np.asarray(episode_starts, np.int64)
        h5.create_dataset("episode_starts", data=starts)
        i = 0
        ends = []
        for b in chunks:
            n = int(np.asarray(b["rewards"]).shape[0])
            for f, d in out.items():
                d[i:i + n] = b[f]
            ends.append(np.flatnonzero(np.asarray(b["terminals"]) | np.asarray(b["timeouts"]))
                        + i + 1)
            i += n
        if i != T:
            raise ValueError(f"chunks held {i} rows, expected {T}")
        ends = np.concatenate(ends) if ends else np.zeros(0, np.int64)
        if not np.array_equal(starts, np.concatenate([[0], ends[:-1]]).astype(np.int64)) or \
                (T and (ends.size == 0 or ends[-1] != T)):
            raise ValueError("episode_starts disagree with the terminals / timeouts written")
    return path
