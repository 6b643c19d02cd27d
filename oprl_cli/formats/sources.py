"""Where a dataset argument points: an HDF5 file, a Minari dataset folder, or a Minari id in the
local Minari root (``MINARI_DATASETS_PATH``). The one place that resolves ids; no file is
opened here."""

from __future__ import annotations

import os
from pathlib import Path

from oprl_cli.errors import FormatError


def minari_root() -> Path:
    return Path(os.environ.get("MINARI_DATASETS_PATH", Path.home() / ".minari" / "datasets"))


def minari_data_dir(p: Path) -> Path | None:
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
            d = minari_data_dir(p)
            if d is None:
                raise FormatError(p, "is a folder but not a Minari dataset (no data/metadata.json)",
                                  "pass a Minari dataset folder, an HDF5 file or a Minari id")
            return "minari", d
        return "hdf5", p
    s = str(src)
    looks_like_id = "-v" in s and not s.endswith((".h5", ".hdf5")) and not s.startswith((".", "/"))
    if looks_like_id:
        d = minari_data_dir(minari_root() / s)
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
