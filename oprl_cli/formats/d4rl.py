"""Writing a dataset as a flat D4RL-style HDF5 file, streamed in chunks.

The layout is what ``d4rl``'s ``OfflineEnv.get_dataset`` and code written for it read: one row
per transition in ``observations``, ``actions``, ``rewards``, ``terminals``, ``timeouts`` (and
``next_observations``), episode boundaries marked by ``terminals | timeouts`` on an episode's last
row, per-step ``infos/*``, and ``metadata/*`` (reference scores and oprl's dataset metadata as
JSON). The root carries oprl's provenance attributes but no ``kind``, so every reader -- oprl's
included -- sees a plain D4RL file. See ``formats/d4rl.md``.

The source is read (through :class:`~oprl_cli.formats.dataset.DatasetReader`) and written in
chunks of rows, so a dataset far larger than memory exports in bounded memory.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Iterator

import h5py
import numpy as np

from oprl_cli.errors import FormatError
from oprl_cli.formats.common import Provenance, atomic_path, jsonable, write_attrs
from oprl_cli.formats.dataset import open_dataset
from oprl_cli.formats.dataset_type import CHUNK_ROWS, FIELDS


def iter_chunks(src: str | os.PathLike, rows: int = CHUNK_ROWS) -> Iterator[dict]:
    """The dataset ``src`` in chunks of ``rows`` transitions (dicts of arrays, ``infos`` a dict),
    through the chunked :class:`~oprl_cli.formats.dataset.DatasetReader`."""
    with open_dataset(src) as rd:
        infos = [f"infos/{k}" for k in rd.infos_keys]
        for _, _, arr in rd.chunks(list(FIELDS) + infos, chunk=rows):
            out = {k: arr[k] for k in FIELDS}
            out["infos"] = {f[len("infos/"):]: arr[f] for f in infos}
            yield out


def dataset_meta(src: str | os.PathLike) -> dict:
    """The dataset's metadata without reading its arrays."""
    with open_dataset(src) as rd:
        return dict(rd.meta)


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
