"""The `dataset` kind: offline trajectories, read from Minari, D4RL-style or oprl HDF5.

In memory a dataset is flat (one row per transition) with episode boundaries marked by
``terminals | timeouts``: the last transition of every episode has one of the two set, and no
other transition does. ``next_observations[t]`` is the observation after ``actions[t]``.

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
import re
import shutil
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from oprl_cli.errors import FormatError
from oprl_cli.formats.common import (
    Provenance,
    atomic_path,
    json_attr,
    jsonable,
    open_h5,
    read_array,
    read_provenance,
    sha256_file,
    str_attr,
    write_attrs,
)
from oprl_cli.formats.schema import Attr, Field, Schema, validate

SCHEMA = Schema(
    kind="dataset",
    version=1,
    fields=(
        Field("observations", "float32", "(T, obs_dim)", "observation before each transition"),
        Field("next_observations", "float32", "(T, obs_dim)", "observation after each transition"),
        Field("actions", "number", "(T, ...)", "action taken: float32 `(T, act_dim)` for a box "
              "action space, int64 `(T,)` for a discrete one"),
        Field("rewards", "float32", "(T,)", "reward of each transition (ground truth unless "
              "relabelled; see `meta.reward`)"),
        Field("terminals", "bool", "(T,)", "the episode ended in a terminal state here"),
        Field("timeouts", "bool", "(T,)", "the episode was cut here (time limit, end of data)"),
        Field("episode_starts", "int64", "(E,)", "row of each episode's first transition, "
              "increasing, first is 0"),
    ),
    attrs=(
        Attr("meta", "json", "dataset metadata: `name`, `task`, `env_spec`, `eval_env_spec`, "
             "`ref_min_score`, `ref_max_score`, `observation_space`, `action_space`, `reward`, "
             "`description`"),
    ),
    groups=("infos",),
)

MINARI_META_ATTR = "oprl_meta"
#: per-step arrays of a dataset, as :meth:`Dataset.read` / :meth:`DatasetReader.read` name them
FIELDS = ("observations", "next_observations", "actions", "rewards", "terminals", "timeouts")
#: rows per chunk when streaming a dataset (about 1-10 MB per array for typical widths)
CHUNK_ROWS = 1 << 16


@dataclass
class Dataset:
    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    next_observations: np.ndarray
    infos: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    source: str = ""  # path or id it was read from
    source_format: str = ""  # "minari", "hdf5" (oprl) or "d4rl"
    provenance: dict = field(default_factory=dict)

    def __post_init__(self):
        self.check()

    # ---- structure -------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.rewards.shape[0])

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def discrete(self) -> bool:
        return self.actions.ndim == 1

    @property
    def act_dim(self) -> int:
        """Action size: the vector size, or the number of choices for a discrete space."""
        if self.discrete:
            sp = self.meta.get("action_space") or {}
            return int(sp.get("n", int(self.actions.max()) + 1 if len(self) else 0))
        return int(self.actions.shape[1])

    @property
    def episode_ends(self) -> np.ndarray:
        """Exclusive end row of each episode."""
        return np.flatnonzero(self.terminals | self.timeouts) + 1

    @property
    def episode_starts(self) -> np.ndarray:
        ends = self.episode_ends
        return np.concatenate([[0], ends[:-1]]).astype(np.int64)

    @property
    def num_episodes(self) -> int:
        return int(self.episode_ends.shape[0])

    def episodes(self) -> list[tuple[int, int]]:
        return list(zip(self.episode_starts.tolist(), self.episode_ends.tolist()))

    def check(self, path: str | None = None) -> None:
        """Invariants; raises FormatError naming ``path`` (or the source)."""
        where = path or self.source or None
        T = self.rewards.shape[0]
        if self.observations.ndim != 2:
            raise FormatError(where, f"observations must be 2-D (T, obs_dim), got shape "
                              f"{self.observations.shape}", "flatten observations first")
        for name in ("observations", "next_observations", "actions", "terminals", "timeouts"):
            a = getattr(self, name)
            if a.shape[0] != T:
                raise FormatError(where, f"'{name}' has {a.shape[0]} rows but 'rewards' has {T}",
                                  "all per-step arrays must have one row per transition")
        if self.next_observations.shape != self.observations.shape:
            raise FormatError(where, "next_observations and observations differ in shape",
                              "re-create the dataset")
        for k, v in self.infos.items():
            if v.shape[0] != T:
                raise FormatError(where, f"info '{k}' has {v.shape[0]} rows, expected {T}",
                                  "infos must have one row per transition")
        if T and not np.isfinite(self.rewards).all():
            n = int((~np.isfinite(self.rewards)).sum())
            raise FormatError(where, f"{n} rewards are NaN or infinite",
                              "clean the rewards or relabel with `oprl relabel`")
        if T and not (self.terminals[-1] or self.timeouts[-1]):
            # the data simply stops: mark the cut
            self.timeouts = self.timeouts.copy()
            self.timeouts[-1] = True

    def read(self, start: int, stop: int, fields=FIELDS) -> dict[str, np.ndarray]:
        """Rows ``[start, stop)`` of ``fields`` (names of :data:`FIELDS` or ``infos/<key>``);
        the same call as :meth:`DatasetReader.read`, so chunked code takes either."""
        out = {}
        for f in fields:
            out[f] = self.infos[f[6:]][start:stop] if f.startswith("infos/") else \
                getattr(self, f)[start:stop]
        return out

    def with_rewards(self, rewards: np.ndarray, reward_meta: dict) -> "Dataset":
        """A copy with rewards replaced (observations etc. shared, not copied)."""
        meta = dict(self.meta)
        meta["reward"] = reward_meta
        return Dataset(self.observations, self.actions, np.asarray(rewards, np.float32),
                       self.terminals, self.timeouts, self.next_observations, self.infos, meta,
                       source=self.source, source_format=self.source_format)

    def summary(self) -> dict:
        lens = self.episode_ends - self.episode_starts
        r = self.rewards
        return {
            "episodes": self.num_episodes,
            "steps": len(self),
            "episode_length": {"min": int(lens.min()) if lens.size else 0,
                               "mean": float(lens.mean()) if lens.size else 0.0,
                               "max": int(lens.max()) if lens.size else 0},
            "observation_space": self.meta.get("observation_space") or
            {"type": "box", "shape": [self.obs_dim]},
            "action_space": self.meta.get("action_space") or
            ({"type": "discrete", "n": self.act_dim} if self.discrete
             else {"type": "box", "shape": [self.act_dim]}),
            "reward": {"mean": float(r.mean()) if r.size else 0.0,
                       "std": float(r.std()) if r.size else 0.0,
                       "min": float(r.min()) if r.size else 0.0,
                       "max": float(r.max()) if r.size else 0.0,
                       "episode_return_mean": float(np.add.reduceat(r, self.episode_starts).mean())
                       if r.size else 0.0},
            "terminals": int(self.terminals.sum()),
            "timeouts": int(self.timeouts.sum()),
            "infos": {k: list(v.shape[1:]) for k, v in self.infos.items()},
        }


# ---- locating sources ------------------------------------------------------------------------

def evaluation_env_spec(meta: dict | None) -> dict | None:
    """The env to evaluate policies of a dataset in: its ``eval_env_spec``, else -- Minari's
    convention (``MinariDataset.recover_environment(eval_env=True)``) -- its ``env_spec``, with
    that spec's ``max_episode_steps`` as the episode length. None when it records neither."""
    meta = meta or {}
    return meta.get("eval_env_spec") or meta.get("env_spec") or None


def minari_root() -> Path:
    return Path(os.environ.get("MINARI_DATASETS_PATH", Path.home() / ".minari" / "datasets"))


def _minari_data_dir(p: Path) -> Path | None:
    if (p / "metadata.json").is_file() and (p / "main_data.hdf5").exists():
        return p
    if (p / "data" / "metadata.json").is_file():
        return p / "data"
    return None


def is_minari_id(src: str | os.PathLike) -> bool:
    """True when ``src`` is no path here but names a dataset in the local Minari root."""
    if Path(src).exists():
        return False
    try:
        return resolve_source(src)[0] == "minari"
    except FormatError:
        return False


def resolve_source(src: str | os.PathLike) -> tuple[str, Path]:
    """Classify a dataset argument: ('minari', data dir) or ('hdf5', file)."""
    p = Path(src)
    if p.exists():
        if p.is_dir():
            d = _minari_data_dir(p)
            if d is None:
                raise FormatError(p, "is a folder but not a Minari dataset (no data/metadata.json)",
                                  "pass a Minari dataset folder, an HDF5 file or a Minari id")
            return "minari", d
        return "hdf5", p
    s = str(src)
    looks_like_id = "-v" in s and not s.endswith((".h5", ".hdf5")) and not s.startswith((".", "/"))
    if looks_like_id:
        d = _minari_data_dir(minari_root() / s)
        if d is not None:
            return "minari", d
        raise FormatError(s, f"no such file, and no Minari dataset with this id under "
                          f"{minari_root()}", "check the id with `minari list local` or set "
                          "MINARI_DATASETS_PATH; oprl cannot download datasets")
    raise FormatError(s, "no such file", "check the path")


def dataset_hash_path(src: str | os.PathLike) -> Path:
    """The file whose SHA-256 identifies a dataset source."""
    fmt, p = resolve_source(src)
    return p / "main_data.hdf5" if fmt == "minari" else p


def dataset_sha256(src: str | os.PathLike) -> str:
    return sha256_file(dataset_hash_path(src))


def read_dataset(src: str | os.PathLike) -> Dataset:
    fmt, p = resolve_source(src)
    if fmt == "minari":
        ds = _read_minari(p, str(src))
    else:
        with open_h5(p) as h5:
            kind = h5.attrs.get("kind")
            kind = kind.decode() if isinstance(kind, bytes) else kind
            if kind is None:
                ds = _read_d4rl(h5, str(p))
            elif kind == "dataset":
                ds = _read_oprl(h5, str(p))
            else:
                raise FormatError(p, f"is an oprl '{kind}' file, not a dataset",
                                  "pass a dataset (Minari folder or id, D4RL or oprl HDF5)")
    ds.source = str(src)
    return ds


def _need(h5, name: str, path: str):
    if name not in h5:
        raise FormatError(path, f"has no '{name}' dataset, so it is not a D4RL-style dataset",
                          "pass a Minari dataset, a D4RL HDF5 file or an oprl dataset")
    return h5[name]


def _read_d4rl(h5, path: str) -> Dataset:
    obs = read_array(h5, _need(h5, "observations", path).name, path, np.float32)
    acts = read_array(h5, _need(h5, "actions", path).name, path)
    rew = read_array(h5, _need(h5, "rewards", path).name, path, np.float32).reshape(-1)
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
    from oprl_cli.formats.d4rl import read_oprl_meta

    meta = {**meta, **(read_oprl_meta(h5) or {})}  # written by `oprl export --format d4rl`
    ds = Dataset(obs, acts, rew, term, tout, nxt, infos, meta, source_format="d4rl")
    ds.check(path)
    return ds


def _read_oprl(h5, path: str) -> Dataset:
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


def _space_from_json(s: str | None) -> dict | None:
    if not s:
        return None
    try:
        d = json.loads(s)
    except ValueError:
        return None
    t = str(d.get("type", "")).lower()
    if t == "box":
        return {"type": "box", "shape": d.get("shape"), "low": d.get("low"), "high": d.get("high")}
    if t == "discrete":
        return {"type": "discrete", "n": int(d.get("n"))}
    if t == "dict":
        return {"type": "dict", "keys": sorted((d.get("subspaces") or {}).keys())}
    return {"type": t}


def _read_minari(data_dir: Path, src: str) -> Dataset:
    meta_path = data_dir / "metadata.json"
    try:
        md = json.loads(meta_path.read_text())
    except (OSError, ValueError) as e:
        raise FormatError(meta_path, f"is not valid JSON ({e})", "re-create the dataset") from e
    if md.get("data_format", "hdf5") != "hdf5":
        return _read_minari_api(data_dir, md, src)
    main = data_dir / "main_data.hdf5"
    obs_l, nxt_l, act_l, rew_l, term_l, trunc_l = [], [], [], [], [], []
    infos_l: dict[str, list] = {}
    with open_h5(main) as h5:
        names = sorted((k for k in h5.keys() if k.startswith("episode_")),
                       key=lambda k: int(k.split("_")[1]))
        if not names:
            raise FormatError(main, "holds no episodes", "re-create the dataset")
        info_keys = None
        for name in names:
            ep = h5[name]
            for need in ("observations", "actions", "rewards", "terminations", "truncations"):
                if need not in ep:
                    raise FormatError(main, f"episode '{name}' has no '{need}'",
                                      "the Minari dataset is damaged; re-create it")
            o = minari_obs_rows(ep["observations"], 0, None)
            n = ep["rewards"].shape[0]
            if o.shape[0] != n + 1:
                raise FormatError(main, f"episode '{name}' has {o.shape[0]} observations for {n} "
                                  "steps (expected steps + 1)", "the Minari dataset is damaged")
            obs_l.append(o[:-1])
            nxt_l.append(o[1:])
            a = ep["actions"][()]
            act_l.append(a)
            rew_l.append(ep["rewards"][()].astype(np.float32))
            te = ep["terminations"][()].astype(bool)
            tr = ep["truncations"][()].astype(bool)
            if n:
                if not (te[-1] or tr[-1]):
                    tr[-1] = True
                # boundaries only at episode ends
                te[:-1] = False
                tr[:-1] = False
                tr[-1] = tr[-1] and not te[-1]
            term_l.append(te)
            trunc_l.append(tr)
            if "infos" in ep:
                keys = [k for k, v in ep["infos"].items() if isinstance(v, h5py.Dataset)]
                if info_keys is None:
                    info_keys = keys
                for k in info_keys:
                    if k in ep["infos"] and ep["infos"][k].dtype.kind in "fiub":
                        v = ep["infos"][k][()]
                        infos_l.setdefault(k, []).append(v[:n])
        file_meta = json_attr(h5, MINARI_META_ATTR, {}) or {}
        prov = read_provenance(h5)
    acts = np.concatenate(act_l)
    if acts.dtype.kind in "iu" and acts.ndim == 1:
        acts = acts.astype(np.int64)
    else:
        acts = acts.astype(np.float32).reshape(acts.shape[0], -1)
    infos = {}
    for k, parts in infos_l.items():
        if len(parts) == len(names):
            try:
                infos[k] = np.concatenate(parts)
            except ValueError:
                pass
    meta = _meta_from_minari(md, file_meta)
    ds = Dataset(np.concatenate(obs_l), acts, np.concatenate(rew_l), np.concatenate(term_l),
                 np.concatenate(trunc_l), np.concatenate(nxt_l), infos, meta,
                 source_format="minari", provenance=prov)
    ds.check(str(main))
    return ds


def minari_obs_rows(o, a: int, b: int | None) -> np.ndarray:
    """Rows ``[a, b)`` of a Minari episode's observations as float32 ``(n, obs_dim)``.

    A Dict observation space is stored as a group per key (nested for nested dicts, as in
    FrankaKitchen's ``achieved_goal``): its ``observation`` entry is the observation when there
    is one (PointMaze, AntMaze, Kitchen, Adroit: the goals are the task, not the state), else
    the entries are flattened and concatenated in sorted key order, recursively.
    """
    if isinstance(o, h5py.Group):
        if "observation" in o:
            return minari_obs_rows(o["observation"], a, b)
        keys = sorted(o.keys())
        if not keys:
            raise FormatError(o.file.filename, f"observation group '{o.name}' is empty",
                              "the Minari dataset is damaged; re-create it")
        return np.concatenate([minari_obs_rows(o[k], a, b) for k in keys], axis=1)
    x = np.asarray(o[a:b] if b is not None else o[a:])
    return x.reshape(x.shape[0], int(np.prod(x.shape[1:]))).astype(np.float32)


def _meta_from_minari(md: dict, file_meta: dict) -> dict:
    meta = dict(file_meta)
    meta.setdefault("name", str(md.get("dataset_id", "")).split("/")[-1].rsplit("-v", 1)[0])
    meta["minari_id"] = md.get("dataset_id")
    for k in ("env_spec", "eval_env_spec"):
        v = md.get(k)
        if isinstance(v, str):
            try:
                v = json.loads(v)
            except ValueError:
                v = None
        if v:
            meta[k] = v
        elif k not in meta:
            meta[k] = None
    for k in ("ref_min_score", "ref_max_score"):
        if md.get(k) is not None:
            meta[k] = float(md[k])
    for k in ("description", "algorithm_name"):
        if md.get(k) is not None:
            meta.setdefault(k, md[k])
    osp = _space_from_json(md.get("observation_space"))
    asp = _space_from_json(md.get("action_space"))
    if osp:
        meta["observation_space"] = osp
    if asp:
        meta["action_space"] = asp
    return meta


def _read_minari_api(data_dir: Path, md: dict, src: str) -> Dataset:
    """Minari datasets in the arrow or parquet backends, through Minari itself."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import minari
    try:
        mds = minari.MinariDataset(str(data_dir))
    except Exception as e:  # noqa: BLE001 - any failure inside Minari is a bad file
        raise FormatError(data_dir, f"Minari cannot load it ({e})", "re-create the dataset") from e
    parts = {k: [] for k in ("o", "n", "a", "r", "te", "tr")}
    for ep in mds.iterate_episodes():
        o = ep.observations
        if isinstance(o, dict):
            o = o["observation"] if "observation" in o else np.concatenate(
                [np.asarray(o[k]).reshape(len(o[k]), -1) for k in sorted(o)], axis=1)
        o = np.asarray(o, np.float32).reshape(len(o), -1)
        parts["o"].append(o[:-1])
        parts["n"].append(o[1:])
        parts["a"].append(np.asarray(ep.actions))
        parts["r"].append(np.asarray(ep.rewards, np.float32))
        te = np.zeros(len(ep.rewards), bool)
        tr = np.zeros(len(ep.rewards), bool)
        if len(te):
            te[-1] = bool(ep.terminations[-1])
            tr[-1] = not te[-1]
        parts["te"].append(te)
        parts["tr"].append(tr)
    acts = np.concatenate(parts["a"])
    acts = acts.astype(np.int64) if acts.ndim == 1 else acts.astype(np.float32)
    return Dataset(np.concatenate(parts["o"]), acts, np.concatenate(parts["r"]),
                   np.concatenate(parts["te"]), np.concatenate(parts["tr"]),
                   np.concatenate(parts["n"]), {}, _meta_from_minari(md, {}),
                   source_format="minari")


# ---- chunked reading: datasets larger than memory ------------------------------------------------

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
            _need(h5, name, self._where)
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
        from oprl_cli.formats.d4rl import read_oprl_meta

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
        self.meta = _meta_from_minari(md, json_attr(h5, MINARI_META_ATTR, {}) or {})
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


# ---- writing ---------------------------------------------------------------------------------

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
    _write_minari(ds, path, prov)
    return path


def _gym_space(desc: dict | None, sample: np.ndarray, discrete: bool):
    import gymnasium as gym

    if discrete:
        n = int((desc or {}).get("n") or int(sample.max()) + 1)
        return gym.spaces.Discrete(n)
    shape = tuple(sample.shape[1:])
    low = (desc or {}).get("low")
    high = (desc or {}).get("high")
    if low is None or high is None or (desc or {}).get("type") != "box":
        return gym.spaces.Box(-np.inf, np.inf, shape, np.float32)
    low = np.array([(-np.inf if v is None else v) for v in np.ravel(low)], np.float32)
    high = np.array([(np.inf if v is None else v) for v in np.ravel(high)], np.float32)
    if low.size != int(np.prod(shape)):
        return gym.spaces.Box(-np.inf, np.inf, shape, np.float32)
    return gym.spaces.Box(low.reshape(shape), high.reshape(shape), shape, np.float32)


def _env_spec(d: dict | None):
    if not d:
        return None
    from gymnasium.envs.registration import EnvSpec

    keep = {k: d[k] for k in ("id", "entry_point", "reward_threshold", "nondeterministic",
                             "max_episode_steps", "order_enforce", "disable_env_checker",
                             "kwargs") if k in d}
    return EnvSpec(**keep)


_MINARI_ID = re.compile(r"^[A-Za-z0-9_-]+(/[A-Za-z0-9_-]+)+-v\d+$")


def minari_id_output(out: str | os.PathLike | None) -> Path | None:
    """The local-root folder for an output named by a Minari id, else None.

    ``-o myns/umaze-v0`` (a namespace, a name ending in ``-v<N>``, no suffix) names a dataset in
    the local Minari root (``$MINARI_DATASETS_PATH``, default ``~/.minari/datasets``), where
    ``minari list local`` and ``minari.load_dataset`` find it -- unless its first component
    is an existing folder here, which makes it an ordinary path.
    """
    if out is None:
        return None
    s = str(out)
    if not _MINARI_ID.match(s) or Path(s.split("/")[0]).exists():
        return None
    return minari_root() / s


def minari_dataset_id(dest: str | os.PathLike) -> str:
    """The Minari id a dataset written to folder ``dest`` gets: its path under the local root
    when it is there (``<root>/myns/umaze-v0`` -> ``myns/umaze-v0``), else ``oprl/<name>``."""
    dest = Path(dest).absolute()
    try:
        rel = dest.relative_to(minari_root().absolute()).as_posix()
    except ValueError:
        rel = None
    if rel and _MINARI_ID.match(rel):
        return rel
    # Minari ids allow only [-_A-Za-z0-9] and must end in -v<N> (e.g. "x.relabeled" -> "x-relabeled-v0")
    safe = "".join(c if (c.isalnum() or c in "-_") else "-" for c in dest.name)
    if not re.search(r"-v\d+$", safe):
        safe = f"{safe}-v0"
    return f"oprl/{safe}"


def _write_minari(ds: Dataset, dest: Path, prov: Provenance) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import minari
        from minari.data_collector import EpisodeBuffer
    from oprl_cli.envs.compat import maze_xml_sandbox  # Minari builds the maze envs itself

    dataset_id = minari_dataset_id(dest)
    obs_space = _gym_space(ds.meta.get("observation_space"), ds.observations, False)
    act_space = _gym_space(ds.meta.get("action_space"), ds.actions, ds.discrete)
    buffers = []
    for i, (s, e) in enumerate(ds.episodes()):
        obs = np.concatenate([ds.observations[s:e], ds.next_observations[e - 1:e]])
        buffers.append(EpisodeBuffer(
            id=i, observations=obs, actions=ds.actions[s:e], rewards=ds.rewards[s:e],
            terminations=ds.terminals[s:e], truncations=ds.timeouts[s:e],
            infos={k: v[s:e] for k, v in ds.infos.items()} or None))
    dest.parent.mkdir(parents=True, exist_ok=True)
    # absolute: Minari mis-joins a relative MINARI_DATASETS_PATH (e.g. `-o name` in the cwd)
    root = Path(tempfile.mkdtemp(prefix=".oprl-minari-", dir=dest.parent)).resolve()
    old_env = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        with warnings.catch_warnings(), maze_xml_sandbox():
            warnings.simplefilter("ignore")
            minari.create_dataset_from_buffers(
                dataset_id, buffers, env=_env_spec(ds.meta.get("env_spec")),
                eval_env=_env_spec(ds.meta.get("eval_env_spec")),
                algorithm_name=ds.meta.get("algorithm_name") or "oprl",
                author="oprl", description=ds.meta.get("description") or "",
                observation_space=obs_space, action_space=act_space,
                ref_min_score=ds.meta.get("ref_min_score"),
                ref_max_score=ds.meta.get("ref_max_score"))
        made = root / dataset_id
        with h5py.File(made / "data" / "main_data.hdf5", "a") as h5:
            write_attrs(h5, prov.attrs(SCHEMA.kind, SCHEMA.version))
            write_attrs(h5, {MINARI_META_ATTR: jsonable(ds.meta)})
        with atomic_path(dest) as tmp:
            os.rename(made, tmp)
    finally:
        if old_env is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old_env
        shutil.rmtree(root, ignore_errors=True)


# ---- writing in chunks -----------------------------------------------------------------------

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
        _copy_minari_with_rewards(rd, rewards, meta, path, prov)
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


def _copy_minari_with_rewards(rd: DatasetReader, rewards: np.ndarray, meta: dict, dest: Path,
                              prov: Provenance) -> None:
    src_dir = rd.path  # .../<name>/data
    with atomic_path(dest) as tmp:
        (tmp / "data").mkdir(parents=True)
        for f in src_dir.iterdir():
            if f.is_file():
                shutil.copyfile(f, tmp / "data" / f.name)
        md_path = tmp / "data" / "metadata.json"
        md = json.loads(md_path.read_text())
        md["dataset_id"] = minari_dataset_id(dest)
        md_path.write_text(json.dumps(md))
        with h5py.File(tmp / "data" / "main_data.hdf5", "a") as h5:
            starts = rd.episode_ends - rd._lens
            for name, s, e in zip(rd._names, starts.tolist(), rd.episode_ends.tolist()):
                d = h5[name]["rewards"]
                d[...] = rewards[s:e].astype(d.dtype).reshape(d.shape)
            write_attrs(h5, prov.attrs(SCHEMA.kind, SCHEMA.version))
            write_attrs(h5, {MINARI_META_ATTR: jsonable(meta)})
