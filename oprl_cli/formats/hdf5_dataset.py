"""Reading oprl's episodic HDF5 datasets and D4RL-style flat HDF5 files whole.

* oprl's own episodic HDF5 (root attribute ``kind = dataset``; :data:`SCHEMA`);
* a D4RL-style flat HDF5 file (``observations``, ``actions``, ``rewards``, ``terminals``,
  ``timeouts``, optional ``next_observations``, ``infos/*`` and ``metadata/*``, with oprl's
  metadata in ``metadata/oprl_meta`` when `oprl export --format d4rl` wrote it).

The chunked reader of the same files is :class:`oprl_cli.formats.dataset.DatasetReader`.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from oprl_cli.errors import FormatError
from oprl_cli.formats.common import json_attr, read_array, read_provenance
from oprl_cli.formats.dataset_type import Dataset, SCHEMA
from oprl_cli.formats.schema import validate


def need_field(h5, name: str, path: str):
    if name not in h5:
        raise FormatError(path, f"has no '{name}' dataset, so it is not a D4RL-style dataset",
                          "pass a Minari dataset, a D4RL HDF5 file or an oprl dataset")
    return h5[name]


def read_d4rl(h5, path: str) -> Dataset:
    obs = read_array(h5, need_field(h5, "observations", path).name, path, np.float32)
    acts = read_array(h5, need_field(h5, "actions", path).name, path)
    rew = read_array(h5, need_field(h5, "rewards", path).name, path, np.float32).reshape(-1)
    T = rew.shape[0]
    if obs.ndim == 1:
        obs = obs[:, None]
    if obs.shape[0] != T or acts.shape[0] != T:
        raise FormatError(path, f"observations ({obs.shape[0]}), actions ({acts.shape[0]}) and "
                          f"rewards ({T}) differ in length", "the file is inconsistent")
    term = h5["terminals"][()].astype(bool).reshape(-1) if "terminals" in h5 else np.zeros(T, bool)
    tout = h5["timeouts"][()].astype(bool).reshape(-1) if "timeouts" in h5 else np.zeros(T, bool)
    if term.shape[0] != T or tout.shape[0] != T:
        raise FormatError(path, "terminals/timeouts differ in length from rewards",
                          "the file is inconsistent")
    tout = tout & ~term
    if "next_observations" in h5:
        nxt = read_array(h5, "next_observations", path, np.float32).reshape(obs.shape)
    else:
        # D4RL files without next_observations: the next row is the next observation; at an
        # episode's end the next row belongs to a new episode, so repeat the last observation
        # (bootstrapping is masked at terminals; at timeouts this is the usual D4RL approximation).
        nxt = np.empty_like(obs)
        nxt[:-1] = obs[1:]
        nxt[-1] = obs[-1]
        ends = np.flatnonzero(term | tout)
        nxt[ends] = obs[ends]
    if acts.dtype.kind in "iu" and acts.ndim == 1:
        acts = acts.astype(np.int64)
    else:
        acts = acts.astype(np.float32).reshape(T, -1)
    infos = {}
    if "infos" in h5 and isinstance(h5["infos"], h5py.Group):
        for k, v in h5["infos"].items():
            if isinstance(v, h5py.Dataset) and v.shape[:1] == (T,) and v.dtype.kind in "fiub":
                infos[k] = v[()]
    meta = {"name": Path(path).stem, "description": "D4RL-style flat HDF5"}
    md = h5.get("metadata") if "metadata" in h5 else None
    if md is not None and isinstance(md, h5py.Group):
        for k in ("ref_min_score", "ref_max_score"):
            if k in md:
                meta[k] = float(md[k][()])
    meta["observation_space"] = {"type": "box", "shape": [int(obs.shape[1])]}
    meta["action_space"] = ({"type": "discrete", "n": int(acts.max()) + 1} if acts.ndim == 1 else
                            {"type": "box", "shape": [int(acts.shape[1])]})
    meta = {**meta, **(read_oprl_meta(h5) or {})}  # written by `oprl export --format d4rl`
    ds = Dataset(obs, acts, rew, term, tout, nxt, infos, meta, source_format="d4rl")
    ds.check(path)
    return ds


def read_oprl(h5, path: str) -> Dataset:
    validate(h5, SCHEMA, path)
    obs = read_array(h5, "observations", path, np.float32)
    nxt = read_array(h5, "next_observations", path, np.float32)
    acts = read_array(h5, "actions", path)
    rew = read_array(h5, "rewards", path, np.float32)
    term = h5["terminals"][()].astype(bool)
    tout = h5["timeouts"][()].astype(bool)
    infos = {}
    if "infos" in h5:
        for k, v in h5["infos"].items():
            infos[k] = v[()]
    meta = json_attr(h5, "meta", {}) or {}
    ds = Dataset(obs, acts, rew, term, tout, nxt, infos, meta, source_format="hdf5",
                 provenance=read_provenance(h5))
    starts = h5["episode_starts"][()]
    if not np.array_equal(starts, ds.episode_starts):
        raise FormatError(path, "episode_starts disagree with terminals/timeouts",
                          "the file is inconsistent; re-create it")
    ds.check(path)
    return ds


def _json_dataset(d) -> dict | None:
    v = d[()]
    v = v.decode() if isinstance(v, bytes) else str(v)
    try:
        out = json.loads(v)
    except ValueError:
        return None
    return out if isinstance(out, dict) else None


def read_oprl_meta(h5) -> dict | None:
    """oprl's dataset metadata stored by :func:`write_d4rl` in ``metadata/oprl_meta``, if any."""
    if "metadata" in h5 and isinstance(h5["metadata"], h5py.Group) and "oprl_meta" in h5["metadata"]:
        return _json_dataset(h5["metadata"]["oprl_meta"])
    return None
