"""`oprl info`: describe any file oprl reads or writes (Python API)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from oprl_cli.errors import FormatError
from oprl_cli.formats import KIND_MODULES, kind_module
from oprl_cli.formats.common import open_h5, read_provenance
from oprl_cli.formats.dataset import read_dataset, resolve_source
from oprl_cli.formats.schema import validate


def describe(path: str) -> dict:
    """A JSON-able description of a dataset or any oprl file."""
    fmt, p = resolve_source(path)
    if fmt == "minari":
        return _describe_dataset(path)
    with open_h5(p) as h5:
        kind = h5.attrs.get("kind")
        kind = kind.decode() if isinstance(kind, bytes) else kind
        if kind is None or kind == "dataset":
            pass
        elif kind not in KIND_MODULES:
            raise FormatError(p, f"has unknown oprl kind '{kind}'", "upgrade oprl")
        else:
            mod = kind_module(kind)
            bound = validate(h5, mod.SCHEMA, str(p))
            out = {"path": str(path), "kind": kind, "schema_version": int(h5.attrs["schema_version"]),
                   "provenance": read_provenance(h5),
                   "sizes": {k: int(v) for k, v in bound.items()}}
            fields = {}
            for f in mod.SCHEMA.fields:
                if f.path in h5:
                    d = h5[f.path]
                    fields[f.path] = {"shape": list(d.shape), "dtype": str(d.dtype)}
            out["fields"] = fields
            extra = getattr(mod, "describe", None)
            if extra is not None:
                out.update(extra(h5, str(p)))
            return out
    return _describe_dataset(path)


def _describe_dataset(path: str) -> dict:
    ds = read_dataset(path)
    meta = ds.meta
    out = {
        "path": str(path),
        "kind": "dataset",
        "format": ds.source_format,
        "schema_version": ds.provenance.get("schema_version"),
        "provenance": ds.provenance,
        "name": meta.get("name"),
        "task": meta.get("task"),
        "env": (meta.get("env_spec") or {}).get("id"),
        "eval_env": (meta.get("eval_env_spec") or {}).get("id"),
        "ref_min_score": meta.get("ref_min_score"),
        "ref_max_score": meta.get("ref_max_score"),
        "reward_source": meta.get("reward") or meta.get("gt_reward"),
    }
    out.update(ds.summary())
    return out


def render_table(d: dict):
    """A rich renderable of :func:`describe`'s output, for stderr."""
    from rich.table import Table

    t = Table(title=f"{d.get('path')}", show_header=False, box=None, pad_edge=False)
    t.add_column(style="bold cyan")
    t.add_column()

    def add(k, v):
        if v is None or v == {} or v == []:
            return
        t.add_row(k, _fmt(v))

    add("kind", d.get("kind"))
    add("format", d.get("format"))
    add("schema version", d.get("schema_version"))
    for k in ("name", "task", "env", "eval_env", "ref_min_score", "ref_max_score"):
        add(k.replace("_", " "), d.get(k))
    if "episodes" in d:
        add("episodes", d["episodes"])
        add("steps", d["steps"])
        el = d["episode_length"]
        add("episode length", f"min {el['min']}  mean {el['mean']:.1f}  max {el['max']}")
        add("observation space", _space(d["observation_space"]))
        add("action space", _space(d["action_space"]))
        r = d["reward"]
        add("reward", f"mean {r['mean']:.4g}  std {r['std']:.4g}  min {r['min']:.4g}  "
            f"max {r['max']:.4g}  mean episode return {r['episode_return_mean']:.4g}")
        add("reward source", d.get("reward_source"))
        add("terminals / timeouts", f"{d['terminals']} / {d['timeouts']}")
        add("infos", d.get("infos"))
    for k, v in (d.get("sizes") or {}).items():
        add(f"size {k}", v)
    for k, v in d.items():
        if k in ("path", "kind", "format", "schema_version", "name", "task", "env", "eval_env",
                 "ref_min_score", "ref_max_score", "episodes", "steps", "episode_length",
                 "observation_space", "action_space", "reward", "reward_source", "terminals",
                 "timeouts", "infos", "sizes", "fields", "provenance"):
            continue
        add(k, v)
    prov = d.get("provenance") or {}
    if prov:
        add("made by", prov.get("command"))
        add("oprl version", prov.get("oprl_version"))
        add("created", prov.get("created"))
        add("seed", prov.get("seed"))
        for ip, h in (prov.get("inputs") or {}).items():
            add("input", f"{ip}  sha256 {str(h)[:16]}…")
    return t


def _space(sp: dict) -> str:
    sp = sp or {}
    t = sp.get("type", "?")
    if t == "discrete":
        return f"discrete, {sp.get('n')} actions"
    out = f"{t} {tuple(sp.get('shape') or ())}"
    lo, hi = sp.get("low"), sp.get("high")
    if lo is not None and hi is not None:
        flo = [x for x in np.ravel(lo) if x is not None]
        fhi = [x for x in np.ravel(hi) if x is not None]
        if flo and fhi and np.isfinite(flo).all() and np.isfinite(fhi).all():
            out += f" in [{min(flo):.3g}, {max(fhi):.3g}]"
    return out


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, dict):
        return ", ".join(f"{k}={_fmt(x)}" for k, x in v.items() if x is not None)
    if isinstance(v, (list, tuple)):
        if len(v) > 8:
            return f"[{', '.join(_fmt(x) for x in v[:8])}, …] ({len(v)})"
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, np.generic):
        return _fmt(v.item())
    return str(v)


__all__ = ["describe", "render_table", "Path"]
