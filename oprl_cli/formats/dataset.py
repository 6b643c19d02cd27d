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

:func:`write_dataset` writes a Minari folder (default) or oprl HDF5, atomically.
"""

from __future__ import annotations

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

def minari_root() -> Path:
    return Path(os.environ.get("MINARI_DATASETS_PATH", Path.home() / ".minari" / "datasets"))


def _minari_data_dir(p: Path) -> Path | None:
    if (p / "metadata.json").is_file() and (p / "main_data.hdf5").exists():
        return p
    if (p / "data" / "metadata.json").is_file():
        return p / "data"
    return None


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
            o = ep["observations"]
            if isinstance(o, h5py.Group):
                key = "observation" if "observation" in o else None
                o = o[key][()] if key else np.concatenate(
                    [o[k][()].reshape(o[k].shape[0], -1) for k in sorted(o.keys())], axis=1)
            else:
                o = o[()]
            o = o.reshape(o.shape[0], -1).astype(np.float32)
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
                    if k in ep["infos"]:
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


def _write_minari(ds: Dataset, dest: Path, prov: Provenance) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import minari
        from minari.data_collector import EpisodeBuffer
    # Minari ids allow only [-_A-Za-z0-9] and must end in -v<N> (e.g. "x.relabeled" -> "x-relabeled-v0")
    safe = "".join(c if (c.isalnum() or c in "-_") else "-" for c in dest.name)
    if not re.search(r"-v\d+$", safe):
        safe = f"{safe}-v0"
    dataset_id = f"oprl/{safe}"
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
        with warnings.catch_warnings():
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
