"""Writing a dataset as a flat D4RL-style HDF5 file, streamed in chunks.

The layout is what ``d4rl``'s ``OfflineEnv.get_dataset`` and code written for it read: one row
per transition in ``observations``, ``actions``, ``rewards``, ``terminals``, ``timeouts`` (and
``next_observations``), episode boundaries marked by ``terminals | timeouts`` on an episode's last
row, per-step ``infos/*``, and ``metadata/*`` (reference scores and oprl's dataset metadata as
JSON). The root carries oprl's provenance attributes but no ``kind``, so every reader -- oprl's
included -- sees a plain D4RL file. See ``formats/d4rl.md``.

The source is read and written in chunks of rows (episode by episode for a Minari source), so a
dataset far larger than memory exports in bounded memory.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Iterator

import h5py
import numpy as np

from oprl_cli.errors import FormatError
from oprl_cli.formats.common import Provenance, atomic_path, jsonable, open_h5, write_attrs

CHUNK_ROWS = 1 << 16
FIELDS = ("observations", "next_observations", "actions", "rewards", "terminals", "timeouts")


def _flat_obs(o) -> np.ndarray:
    """A Minari episode's observations as float32 rows (dict spaces: 'observation', else the
    sorted keys concatenated -- the same rule as the dataset reader)."""
    if isinstance(o, h5py.Group):
        if "observation" in o:
            o = o["observation"][()]
        else:
            o = np.concatenate([o[k][()].reshape(o[k].shape[0], -1) for k in sorted(o.keys())],
                               axis=1)
    else:
        o = o[()]
    return o.reshape(o.shape[0], -1).astype(np.float32)


def _flat_chunks(h5, path: str, rows: int) -> Iterator[dict]:
    """Chunks of a flat file (oprl HDF5 or D4RL), with the reader's boundary rules."""
    if "rewards" not in h5 or "observations" not in h5 or "actions" not in h5:
        raise FormatError(path, "is not a flat dataset (no observations/actions/rewards)",
                          "pass a dataset")
    T = int(h5["rewards"].shape[0])
    has_next = "next_observations" in h5
    infos = [k for k, v in h5["infos"].items() if isinstance(v, h5py.Dataset)
             and v.shape[:1] == (T,)] if "infos" in h5 and isinstance(h5["infos"], h5py.Group) \
        else []
    for a in range(0, T, rows):
        b = min(T, a + rows)
        obs = h5["observations"][a:b].astype(np.float32).reshape(b - a, -1)
        term = h5["terminals"][a:b].astype(bool).reshape(-1) if "terminals" in h5 else \
            np.zeros(b - a, bool)
        tout = h5["timeouts"][a:b].astype(bool).reshape(-1) if "timeouts" in h5 else \
            np.zeros(b - a, bool)
        tout &= ~term
        if b == T and b > a and not (term[-1] or tout[-1]):
            tout[-1] = True
        if has_next:
            nxt = h5["next_observations"][a:b].astype(np.float32).reshape(obs.shape)
        else:  # the reader's rule: the next row, or the row itself at an episode's end
            nxt = np.empty_like(obs)
            nxt[:-1] = obs[1:]
            nxt[-1] = h5["observations"][b].astype(np.float32).reshape(-1) if b < T else obs[-1]
            ends = np.flatnonzero(term | tout)
            nxt[ends] = obs[ends]
        acts = h5["actions"][a:b]
        acts = acts.astype(np.int64) if acts.dtype.kind in "iu" and acts.ndim == 1 else \
            acts.astype(np.float32).reshape(b - a, -1)
        yield {"observations": obs, "next_observations": nxt, "actions": acts,
               "rewards": h5["rewards"][a:b].astype(np.float32).reshape(-1),
               "terminals": term, "timeouts": tout,
               "infos": {k: h5["infos"][k][a:b] for k in infos}}


def _minari_chunks(main: Path, rows: int) -> Iterator[dict]:
    """A Minari hdf5 backend's episodes, one (or a few, up to ``rows``) per chunk."""
    with open_h5(main) as h5:
        names = sorted((k for k in h5.keys() if k.startswith("episode_")),
                       key=lambda k: int(k.split("_")[1]))
        if not names:
            raise FormatError(main, "holds no episodes", "re-create the dataset")
        info_keys = None
        buf: list[dict] = []
        n_buf = 0
        for name in names:
            ep = h5[name]
            o = _flat_obs(ep["observations"])
            n = int(ep["rewards"].shape[0])
            if o.shape[0] != n + 1:
                raise FormatError(main, f"episode '{name}' has {o.shape[0]} observations for {n} "
                                  "steps (expected steps + 1)", "the Minari dataset is damaged")
            te = np.zeros(n, bool)
            tr = np.zeros(n, bool)
            if n:
                te[-1] = bool(ep["terminations"][n - 1])
                tr[-1] = not te[-1]
            a = ep["actions"][()]
            a = a.astype(np.int64) if a.dtype.kind in "iu" and a.ndim == 1 else \
                a.astype(np.float32).reshape(n, -1)
            infos = {}
            if "infos" in ep:
                keys = [k for k, v in ep["infos"].items() if isinstance(v, h5py.Dataset)]
                info_keys = keys if info_keys is None else [k for k in info_keys if k in keys]
                infos = {k: ep["infos"][k][:n] for k in keys}
            buf.append({"observations": o[:-1], "next_observations": o[1:], "actions": a,
                        "rewards": ep["rewards"][()].astype(np.float32), "terminals": te,
                        "timeouts": tr, "infos": infos})
            n_buf += n
            if n_buf >= rows:
                yield _cat(buf, info_keys)
                buf, n_buf = [], 0
        if buf:
            yield _cat(buf, info_keys)


def _cat(parts: list[dict], info_keys) -> dict:
    out = {k: np.concatenate([p[k] for p in parts]) for k in FIELDS}
    out["infos"] = {k: np.concatenate([p["infos"][k] for p in parts]) for k in (info_keys or [])
                    if all(k in p["infos"] for p in parts)}
    return out


def iter_chunks(src: str | os.PathLike, rows: int = CHUNK_ROWS) -> Iterator[dict]:
    """The dataset ``src`` in chunks of about ``rows`` transitions (dicts of arrays)."""
    from oprl_cli.formats.dataset import read_dataset, resolve_source

    fmt, p = resolve_source(src)
    if fmt == "minari":
        md = json.loads((p / "metadata.json").read_text())
        if md.get("data_format", "hdf5") == "hdf5":
            yield from _minari_chunks(p / "main_data.hdf5", rows)
            return
        ds = read_dataset(src)  # arrow / parquet: through Minari itself
        for a in range(0, len(ds), rows):
            b = min(len(ds), a + rows)
            yield {k: getattr(ds, k)[a:b] for k in FIELDS} | \
                {"infos": {k: v[a:b] for k, v in ds.infos.items()}}
        return
    with open_h5(p) as h5:
        yield from _flat_chunks(h5, str(p), rows)


def dataset_meta(src: str | os.PathLike) -> dict:
    """The dataset's metadata without reading its arrays."""
    from oprl_cli.formats.common import json_attr
    from oprl_cli.formats.dataset import (MINARI_META_ATTR, _meta_from_minari, resolve_source)

    fmt, p = resolve_source(src)
    if fmt == "minari":
        md = json.loads((p / "metadata.json").read_text())
        file_meta = {}
        if (p / "main_data.hdf5").exists():
            with open_h5(p / "main_data.hdf5") as h5:
                file_meta = json_attr(h5, MINARI_META_ATTR, {}) or {}
        return _meta_from_minari(md, file_meta)
    with open_h5(p) as h5:
        if h5.attrs.get("kind") is not None:
            return json_attr(h5, "meta", {}) or {}
        meta = {"name": p.stem}
        if "metadata" in h5 and isinstance(h5["metadata"], h5py.Group):
            md = h5["metadata"]
            if "oprl_meta" in md:
                meta = _json_dataset(md["oprl_meta"]) or meta
            for k in ("ref_min_score", "ref_max_score"):
                if k in md:
                    meta[k] = float(md[k][()])
        return meta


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


def write_d4rl(chunks, path: str | os.PathLike, meta: dict, prov: Provenance,
               next_observations: bool = True) -> dict:
    """Write the chunks (from :func:`iter_chunks`) as a D4RL-style file, atomically; returns
    ``{"steps", "episodes"}``."""
    path = Path(path)
    steps = episodes = 0
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as h5:
            attrs = prov.attrs("d4rl", 1)
            attrs.pop("kind", None)  # no kind: a plain D4RL file to every reader
            attrs.pop("schema_version", None)
            write_attrs(h5, attrs)
            made: dict[str, h5py.Dataset] = {}
            names = [f for f in FIELDS if next_observations or f != "next_observations"]
            for ch in chunks:
                n = int(ch["rewards"].shape[0])
                if n == 0:
                    continue
                cols = {k: ch[k] for k in names}
                cols.update({f"infos/{k}": v for k, v in ch["infos"].items()})
                if not made:
                    for k, v in cols.items():
                        v = np.asarray(v)
                        row_bytes = v.dtype.itemsize * int(np.prod(v.shape[1:], dtype=np.int64))
                        rows = max(1, min(CHUNK_ROWS, (1 << 20) // max(1, row_bytes)))
                        made[k] = h5.create_dataset(
                            k, shape=(0,) + v.shape[1:], maxshape=(None,) + v.shape[1:],
                            dtype=v.dtype, chunks=(rows,) + v.shape[1:])
                missing = set(made) ^ set(cols)
                if missing:
                    raise FormatError(path, f"the source's columns change between chunks "
                                      f"({', '.join(sorted(missing))})",
                                      "every episode must have the same infos")
                for k, v in cols.items():
                    d = made[k]
                    d.resize(steps + n, axis=0)
                    d[steps:steps + n] = v
                steps += n
                episodes += int((ch["terminals"] | ch["timeouts"]).sum())
            if not made:
                raise FormatError(path, "the dataset holds no transitions", "nothing to export")
            g = h5.require_group("metadata")
            for k in ("ref_min_score", "ref_max_score"):
                if meta.get(k) is not None:
                    g.create_dataset(k, data=float(meta[k]))
            g.create_dataset("oprl_meta", data=json.dumps(jsonable(meta)),
                             dtype=h5py.string_dtype())
    return {"steps": steps, "episodes": episodes}
