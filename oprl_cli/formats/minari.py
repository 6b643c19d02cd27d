"""Minari datasets: reading a Minari folder (or id) whole, writing one, and copying one with
new rewards; Minari ids as outputs (:func:`minari_id_output`).

A Minari dataset is a folder holding ``data/metadata.json`` and ``data/main_data.hdf5`` (or
that ``data`` folder itself), or a dataset id such as ``oprl/maze2d-umaze-v0`` looked up under
the local Minari root (:mod:`oprl_cli.formats.sources`). The chunked reader is
:class:`oprl_cli.formats.dataset.DatasetReader`.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import warnings
from pathlib import Path

import h5py
import numpy as np

from oprl_cli.errors import FormatError
from oprl_cli.formats.common import (Provenance, atomic_path, json_attr, jsonable, open_h5,
                                     read_provenance, write_attrs)
from oprl_cli.formats.dataset_type import Dataset, MINARI_META_ATTR, SCHEMA
from oprl_cli.formats.sources import minari_root
from oprl_cli.paths import maze_xml_sandbox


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


def read_minari(data_dir: Path, src: str) -> Dataset:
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
    meta = meta_from_minari(md, file_meta)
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


def meta_from_minari(md: dict, file_meta: dict) -> dict:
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
                   np.concatenate(parts["n"]), {}, meta_from_minari(md, {}),
                   source_format="minari")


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


def write_minari(ds: Dataset, dest: Path, prov: Provenance) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import minari
        from minari.data_collector import EpisodeBuffer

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


def copy_minari_with_rewards(rd, rewards: np.ndarray, meta: dict, dest: Path,
                              prov: Provenance) -> None:
    """A copy of the Minari dataset open in ``rd`` (a
    :class:`~oprl_cli.formats.dataset.DatasetReader`) at ``dest``, its rewards replaced."""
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
