"""`oprl info`: describe any file oprl reads or writes (Python API)."""

from __future__ import annotations

import datetime as dt
from collections import Counter
from pathlib import Path

import numpy as np
from rich.table import Table

from oprl_cli.envs.task_rewards import get_task_reward
from oprl_cli.errors import FormatError, OprlError
from oprl_cli.formats import KIND_MODULES, kind_module
from oprl_cli.formats.common import open_h5, read_provenance
from oprl_cli.formats.dataset import read_dataset
from oprl_cli.formats.eval_report import read_eval_report
from oprl_cli.formats.labels import read_labels
from oprl_cli.formats.policy import read_policy
from oprl_cli.formats.pool import read_pool
from oprl_cli.formats.queries import read_queries
from oprl_cli.formats.reward_model import read_reward_model
from oprl_cli.formats.sources import resolve_source
from oprl_cli.formats.schema import validate
from oprl_cli.lineage import labels_pool
from oprl_cli.reward.agreement import agreement_report
from oprl_cli.reward.fit import label_counts
from oprl_cli.reward.pool import load_dataset_checked
from oprl_cli.rl.evaluate import iqm, standard_error


def describe(path: str, task: str | None = None) -> dict:
    """A JSON-able description of a dataset or any oprl file; with ``task`` (datasets only)
    also :func:`task_summary`'s ``task_metrics``."""
    fmt, p = resolve_source(path)
    if fmt == "minari":
        return _describe_dataset(path, task)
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
            out = {"path": str(path), "kind": kind,
                   "schema_version": int(h5.attrs["schema_version"]),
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
    if task is not None and kind is not None and kind != "dataset":
        raise FormatError(p, f"is an oprl '{kind}' file; --task summarises a dataset's episodes",
                          "pass a dataset, or drop --task")
    if kind in CONTENT:
        out.update(CONTENT[kind](p))
        return out
    if kind is not None and kind != "dataset":
        return out
    return _describe_dataset(path, task)


def task_summary(ds, task: str) -> dict:
    """The task reward's return and behaviour metric per episode of a dataset, summarised
    (mean, standard error, min, max over episodes): what the data itself shows, the "data"
    column beside an evaluated policy (``oprl eval --task`` counts the same way: the reward of
    each step's next state; the metric over the first state and every next state)."""
    tr = get_task_reward(task)
    rets, mets = [], {}
    for a, b in ds.episodes():
        obs, nxt = ds.observations[a:b], ds.next_observations[a:b]
        rets.append(float(np.asarray(tr(obs, ds.actions[a:b], nxt, ds.meta), np.float64).sum()))
        if tr.metric is not None and b > a:
            states = np.concatenate([obs[:1], nxt])
            for k, v in tr.metric(states, ds.meta).items():
                mets.setdefault(k, []).append(float(v))

    def st(v) -> dict:
        v = np.asarray(v, np.float64)
        se = float(v.std(ddof=1) / np.sqrt(v.size)) if v.size > 1 else None
        return {"mean": float(v.mean()), "se": se, "min": float(v.min()), "max": float(v.max())}

    return {"name": task, "episodes": len(rets), "return": st(rets) if rets else None,
            "behaviour": {k: st(v) for k, v in mets.items()}}


def _describe_dataset(path: str, task: str | None = None) -> dict:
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
    if task is not None:
        out["task_metrics"] = task_summary(ds, task)
    return out


# ---- content summaries, one per file kind -------------------------------------------------------

def _stats(x) -> dict | None:
    v = np.asarray(x, np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    return {"min": float(v.min()), "mean": float(v.mean()), "max": float(v.max())}


def _labels(p) -> dict:


    lab = read_labels(p)
    found, how = labels_pool(lab, p)
    t = lab.time[np.isfinite(lab.time)] if len(lab) else np.zeros(0)
    out = {"answers": label_counts(lab),
           "teachers": dict(Counter(lab.teacher).most_common()),
           "dataset": lab.dataset, "dataset_sha256": lab.dataset_sha256,
           "pool": {"path": found, "sha256": lab.pool_sha256, "found": how if found else None,
                    "note": None if found else how},
           "writes": len(lab.history)}
    if t.size:
        out["answered"] = {"first": _iso(t.min()), "last": _iso(t.max())}
    out["agreement"] = _agreement(lab, p)
    return out


def _agreement(lab, p) -> dict:
    """Per annotator: answers, agreement with the others, with gold pairs and with the
    rational teacher on the dataset's rewards (when the dataset is found)."""
    ds, note = None, None
    if len(lab):
        try:
            ds, _ = load_dataset_checked(lab.dataset, lab.dataset_sha256, near=p)
        except (OprlError, OSError) as e:
            note = f"dataset not found ({str(e).split(';')[0]}): no agreement with the teacher"
    rep = agreement_report(lab, ds)
    if note:
        rep["rational_teacher"] = note
    return rep


def _iso(t: float) -> str:
    return dt.datetime.fromtimestamp(float(t), dt.timezone.utc).isoformat(timespec="seconds")


def _queries(p) -> dict:
    q = read_queries(p)
    out = {"queries": len(q), "acquisition": q.acquisition,
           "requested_acquisition": (q.requested_acquisition
                                     if q.requested_acquisition != q.acquisition else None),
           "model": q.model or None, "score": _stats(q.score),
           "snippet_length": sorted({int(x) for x in np.unique(q.length)}) if len(q) else [],
           "pool": str(q.pool), "dataset": str(q.dataset), "search": q.search or None,
           "ties": queries_ties(q.search)}
    return out


def queries_ties(search: dict | None) -> str | None:
    """The search's ties in words (None when no model scored, or a file from before ties were
    recorded): how many scored pairs shared the top score, and how many the tie-break could
    not tell apart."""
    s = search or {}
    if s.get("top_ties") is None:
        return None
    top = s.get("top_score")
    txt = f"{s['top_ties']} of {s.get('scored')} scored pairs share the top score" + \
        (f" {top:.4g}" if isinstance(top, (int, float)) else "")
    tb = s.get("tie_break")
    if tb == "soft":
        txt += f"; {s.get('top_ties_after')} left after --tie-break soft"
    elif tb:
        txt += f"; --tie-break {tb} picks among them arbitrarily"
    if s.get("cut_ties") is not None and s.get("cut_ties") != s.get("top_ties"):
        txt += f"; {s['cut_ties']} share the last query's score"
    return txt


def _pool(p) -> dict:
    pl = read_pool(p)
    held = np.asarray(pl.heldout_snippet, bool)
    return {"snippets": {"total": int(held.size), "candidate": int((~held).sum()),
                         "heldout": int(held.sum()),
                         "episodes": int(np.unique(pl.episodes).size)},
            "snippet_length": int(pl.snippet_length),
            "pairs": {"candidate": int(pl.pairs.shape[0]), "heldout": int(pl.heldout.shape[0])},
            "dataset": str(pl.dataset), "dataset_steps": int(pl.dataset_steps),
            "dataset_sha256": pl.dataset_sha256}


def _reward_model(p) -> dict:
    f = read_reward_model(p)
    c, m = f["config"], f["metrics"] or {}
    kind = c.get("kind")
    members = int(c.get("members", 1)) if kind == "ensemble" else None
    in_dim = f["obs_dim"] + (f["act_dim"] if c.get("use_actions") else 0)
    arch = [in_dim, *[int(h) for h in c.get("hidden", [])], 1]
    what = (f"{members}-member ensemble" if kind == "ensemble" else
            f"MC dropout (p={c.get('dropout')}, {c.get('mc_samples')} samples)")
    out = {"model": f"{what}, {'state-action' if c.get('use_actions') else 'state'} MLP "
                    f"{'-'.join(map(str, arch))}",
           "reward_kind": kind, "members": members, "architecture": arch,
           "inputs": "state-action" if c.get("use_actions") else "state",
           "dataset": f.get("dataset"), "labels": f.get("labels")}
    trained = {k: m.get(k) for k in ("pairs", "equal_pairs") if m.get(k) is not None}
    if isinstance(m.get("answers"), dict):
        trained["answers"] = m["answers"]
    out["trained_on"] = trained or None
    out["epochs"] = m.get("epochs")
    out["epochs_total"] = m.get("epochs_total")
    for k in ("train_loss", "train_accuracy", "heldout_accuracy", "heldout_pairs",
              "heldout_pool", "heldout_pool_via", "warm_start", "fit_s"):
        out[k] = m.get(k)
    if out["heldout_accuracy"] is None:
        out["heldout"] = "not measured"
    return out


def _reward_text(rew) -> str | None:
    if not isinstance(rew, dict):
        return rew
    src = rew.get("source")
    if src == "model":
        s = f"learnt reward model {rew.get('model')}"
    elif src in ("ground-truth", "gt", "env"):
        s = f"ground truth ({rew.get('name') or src})"
    else:
        s = str(src)
    if rew.get("normalize") not in (None, "none"):
        s += f", normalised {rew['normalize']}"
    return s


def _policy(p) -> dict:
    pf = read_policy(p)
    tr = pf.training or {}
    rew = (pf.dataset_meta or {}).get("reward")
    return {"training_length": {"units": tr.get("units"), "total": tr.get("total"),
                                "unit": tr.get("unit")},
            "training_reward": _reward_text(rew),
            "training_reward_record": rew if isinstance(rew, dict) else None}


def _eval_report(p) -> dict:
    rep = read_eval_report(p)
    rows = []
    metrics = [k for k in ("return", "d4rl_score", "score", "success_rate") if k in rep.summary]
    for i, pol in enumerate(rep.policies):
        sel = np.asarray(rep.unit_policy) == i
        row = {"policy": pol.get("path") or pol.get("algo"), "algo": pol.get("algo"),
               "reward": _reward_text(pol.get("reward")), "units": int(sel.sum()),
               "episodes": int(sel.sum()) * int(rep.returns.shape[1])}
        for k in metrics:
            units = np.asarray(rep.summary[k].get("units") or [], np.float64)
            if units.shape[0] != sel.shape[0]:
                continue
            v = units[sel]
            row[k] = {"mean": float(v.mean()) if v.size else None,
                      "se": standard_error(v), "iqm": iqm(v) if v.size else None}
        rows.append(row)
    return {"scores": rows}


CONTENT = {"labels": _labels, "queries": _queries, "pool": _pool,
           "reward-model": _reward_model, "policy": _policy, "eval-report": _eval_report}


def render_table(d: dict):
    """A rich renderable of :func:`describe`'s output, for stderr."""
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
    tm = d.get("task_metrics")
    if tm:
        def ms(x):
            se = "" if x.get("se") is None else f" ± {x['se']:.3g}"
            return f"mean {x['mean']:.4g}{se}  min {x['min']:.4g}  max {x['max']:.4g}"

        add(f"task {tm['name']}", f"{tm['episodes']} episodes")
        if tm.get("return"):
            add("  return per episode", ms(tm["return"]))
        for k, v in (tm.get("behaviour") or {}).items():
            add(f"  {k} per episode", ms(v))
    for k, v in (d.get("sizes") or {}).items():
        add(f"size {k}", v)
    for k, v in d.items():
        if k in ("path", "kind", "format", "schema_version", "name", "task", "env", "eval_env",
                 "ref_min_score", "ref_max_score", "episodes", "steps", "episode_length",
                 "observation_space", "action_space", "reward", "reward_source", "terminals",
                 "timeouts", "infos", "sizes", "fields", "provenance", "scores", "task_metrics",
                 "training_reward_record"):
            continue
        if k == "teachers" and isinstance(v, dict):
            v = "; ".join(f"{n} x {t}" for t, n in v.items())
        if k == "agreement" and isinstance(v, dict):
            for row in _agreement_rows(v):
                add(*row)
            continue
        add(k.replace("_", " "), v)
    for row in d.get("scores") or []:
        cells = []
        for m in ("return", "d4rl_score", "score", "success_rate"):
            s = row.get(m)
            if s and s.get("mean") is not None:
                se = f" ± {s['se']:.3g}" if s.get("se") is not None else ""
                cells.append(f"{m.replace('_', ' ')} {s['mean']:.4g}{se} (iqm {s['iqm']:.4g})")
        add(f"score {row.get('policy')}", f"{row.get('algo')}, {row.get('units')} seed(s) x "
            f"{row.get('episodes') // max(1, row.get('units') or 1)} episodes: " +
            "; ".join(cells))
    prov = d.get("provenance") or {}
    if prov:
        add("made by", prov.get("command"))
        add("oprl version", prov.get("oprl_version"))
        add("created", prov.get("created"))
        add("seed", prov.get("seed"))
        for ip, h in (prov.get("inputs") or {}).items():
            add("input", f"{ip}  sha256 {str(h)[:16]}…")
    return t


def _pct(x) -> str:
    return "n/a" if x is None else f"{100 * x:.1f} %"


def _agreement_rows(a: dict) -> list[tuple[str, str]]:
    """Table rows of :func:`_agreement`: one per annotator, one per pair of annotators."""
    rows = []
    for e in a.get("annotators") or []:
        parts = [f"{e['pairs']} pairs ({e['skipped']} skipped)"]
        g = e.get("gold") or {}
        if g.get("pairs"):
            parts.append(f"gold {_pct(g['agreement'])} of {g['pairs']}")
        t = e.get("rational_teacher")
        if t and t.get("pairs"):
            parts.append(f"rational teacher {_pct(t['agreement'])} of {t['pairs']}")
        rows.append((f"annotator {e['name']}", "; ".join(parts)))
    for w in a.get("pairwise") or []:
        k = w.get("cohen_kappa")
        rows.append((f"  {w['a']} ~ {w['b']}", f"{_pct(w['agreement'])} of {w['shared']} shared "
                     f"pairs, Cohen's kappa {'n/a' if k is None else f'{k:.3f}'}"))
    f = a.get("fleiss_kappa") or {}
    if f.get("pairs"):
        k = f.get("kappa")
        rows.append(("Fleiss' kappa", f"{'n/a' if k is None else f'{k:.3f}'} over {f['pairs']} "
                     f"pairs rated by more than 2 annotators"))
    if isinstance(a.get("rational_teacher"), str):
        rows.append(("rational teacher", a["rational_teacher"]))
    return rows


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
        return ", ".join(f"{k}={'(' + _fmt(x) + ')' if isinstance(x, dict) else _fmt(x)}"
                         for k, x in v.items() if x is not None)
    if isinstance(v, (list, tuple)):
        if len(v) > 8:
            return f"[{', '.join(_fmt(x) for x in v[:8])}, …] ({len(v)})"
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, np.generic):
        return _fmt(v.item())
    return str(v)


__all__ = ["describe", "render_table", "Path"]
