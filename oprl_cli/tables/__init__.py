"""The paper's tables from the files the pipeline writes (``oprl table``).

Inputs are recognised by content, not by name:

* ``oprl degradation`` results (JSON with ``degradation_pct`` and ``table``) -> the
  degradation table: GT / Avg / Zero / Random mean ± SE and the degradation %, one row per
  (dataset, algorithm);
* ``oprl learn-reward`` summaries (``summary.json``: acquisition, seed, schedule, held-out
  accuracy after every round) -> the held-out accuracy table and its learning curves (a run
  made with an explicit ``--tie-break T`` is its own column, ``ACQ/T``);
* ``oprl eval`` reports of policies trained on a learned reward, evaluated with
  ``--random-return`` and ``--gt-return`` (the paper's score: uniform random policy 0, the
  GT-reward policy 100) -> the OPRL table: mean ± SE over seeds of that score per dataset and
  acquisition.

An evaluated policy is matched to its learn-reward run through the SHA-256 of the reward model
its training data was relabelled with (``meta.reward.model_sha256`` of the relabelled dataset,
which the policy file and so the eval report record): the run's final ``reward.h5`` gives the
OPRL table's cell, a ``reward-RR.h5`` (``learn-reward --keep-models``) the point of round RR on
the normalised-return learning curve.

With rliable installed (``pip install 'oprl[stats]'``), :func:`add_statistics` adds to both the
accuracy and the OPRL tables each acquisition's IQM with a stratified-bootstrap 95 % interval
and its probability of improvement over Random with the paired per-seed differences
(:mod:`oprl_cli.tables.stats`); the curves then show IQM with bootstrap bands.

:func:`load_inputs` reads and classifies; :func:`degradation_table`, :func:`oprl_table` and
:func:`accuracy_table` are pure functions of what was read; :func:`markdown` and :func:`csv_rows`
format them; :func:`write_tables` writes every file (and the PNG learning curves,
:mod:`oprl_cli.tables.plot`).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

from oprl_cli.errors import FormatError, OprlError

#: the paper's acquisitions in its column order, with its column names
ACQ_NAMES = {"random": "Random", "ensem-dis": "EnsemDis", "ensem-info": "EnsemInfo",
             "drop-dis": "DropDis", "drop-info": "DropInfo", "ensem-soft": "EnsemSoft",
             "ensem-ent": "EnsemEnt", "ensem-kcenter": "EnsemKCenter", "drop-soft": "DropSoft",
             "drop-ent": "DropEnt", "drop-kcenter": "DropKCenter",
             # random queries on an MC-dropout model (`--acq random --kind dropout`): a control
             # for the drop-* rows, never the baseline they are compared with
             "random~dropout": "Random (dropout model)"}
#: the paper's dataset order (others follow alphabetically)
DATASET_ORDER = ["maze2d-umaze", "maze2d-medium", "maze2d-large", "maze2d-open",
                 "halfcheetah-random", "hopper-random", "cartpole-free"]
ALGO_ORDER = ["awr", "iql", "cql", "bcq", "bear", "bc"]


# ---- reading ---------------------------------------------------------------------------------

@dataclass
class LearnRun:
    """One ``oprl learn-reward`` run (its ``summary.json``)."""
    path: str
    dataset: str  # display name
    acquisition: str
    seed: int
    initial: int
    per_round: int
    rounds: int
    history: list[dict]  # per round: round, labels, heldout_accuracy
    models: dict[str, int]  # reward-model SHA-256 -> round it is the model of

    @property
    def schedule(self) -> tuple[int, int, int]:
        return (self.initial, self.per_round, self.rounds)

    def labels_after(self, r: int) -> int:
        for h in self.history:
            if int(h["round"]) == r:
                return int(h["labels"])
        return self.initial + r * self.per_round


@dataclass
class EvalUnit:
    """One evaluated policy of an eval report: its per-unit scores and returns."""
    report: str
    policy: str
    model_sha256: str | None
    reward_source: str | None
    score: list[float] | None  # the paper's score per unit (None: no references in the report)
    returns: list[float]
    random_return: float | None
    gt_return: float | None


@dataclass
class Inputs:
    degradation: list[tuple[str, dict]] = field(default_factory=list)  # (path, results)
    runs: list[LearnRun] = field(default_factory=list)
    evals: list[EvalUnit] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)  # files in folders that are none of these


def _kind_of_json(obj) -> str | None:
    if not isinstance(obj, dict):
        return None
    if "degradation_pct" in obj and isinstance(obj.get("table"), dict):
        return "degradation"
    if isinstance(obj.get("history"), list) and "acquisition" in obj:
        return "learn-summary"
    return None


def _dataset_name(path: str | None, cache: dict) -> str:
    """The dataset's recorded name (``meta.name``, e.g. maze2d-umaze), else its file stem."""
    if not path:
        return "?"
    if path in cache:
        return cache[path]
    name = None
    try:
        from oprl_cli.formats.dataset import open_dataset

        with open_dataset(path) as rd:
            name = (rd.meta or {}).get("name")
    except Exception:  # noqa: BLE001 - a moved or foreign dataset: fall back to the file name
        name = None
    if not name:
        p = Path(path)
        name = p.name[:-3] if p.name.endswith(".h5") else p.name
    cache[path] = str(name)
    return cache[path]


def _sha(path: Path) -> str:
    from oprl_cli.formats.common import sha256_file

    return sha256_file(path)


def _learn_run(path: Path, obj: dict, names: dict) -> LearnRun:
    folder = path.parent
    try:
        hist = [{"round": int(h["round"]), "labels": int(h["labels"]),
                 "heldout_accuracy": _num(h.get("heldout_accuracy"))} for h in obj["history"]]
        rounds = int(obj["rounds"])
        acq = str(obj["acquisition"])
        if obj.get("tie_break") and acq != "random":
            acq = f"{acq}/{obj['tie_break']}"
        if acq == "random" and (obj.get("reward_config") or {}).get("kind") == "dropout":
            acq = "random~dropout"  # random queries, an MC-dropout model: not the baseline
        run = LearnRun(str(path), _dataset_name(obj.get("dataset"), names), acq,
                       int(obj["seed"]), int(obj["initial"]), int(obj["per_round"]), rounds,
                       hist, {})
    except (KeyError, TypeError, ValueError) as e:
        raise FormatError(path, f"is not a complete learn-reward summary ({e})",
                          "re-run `oprl learn-reward`") from e
    final = folder / Path(str(obj.get("reward", "reward.h5"))).name
    if final.exists():
        run.models[_sha(final)] = rounds
    for p in sorted(folder.glob("reward-[0-9]*.h5")):
        try:
            r = int(p.stem.split("-")[-1])
        except ValueError:
            continue
        run.models.setdefault(_sha(p), r)
    return run


def _num(v) -> float | None:
    if v is None:
        return None
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None  # summaries write non-finite numbers as strings ("nan")
    return x if math.isfinite(x) else None


def _eval_units(path: Path) -> list[EvalUnit]:
    from oprl_cli.formats.eval_report import read_eval_report

    rep = read_eval_report(path)
    s = rep.summary or {}
    score_units = (s.get("score") or {}).get("units")
    ret_units = (s.get("return") or {}).get("units")
    if ret_units is None:
        ret_units = [float(sum(r) / len(r)) for r in rep.returns.tolist()]
    refs = rep.references or {}
    out = []
    for i, pol in enumerate(rep.policies):
        idx = [u for u in range(len(rep.unit_policy)) if int(rep.unit_policy[u]) == i]
        rec = pol.get("reward") if isinstance(pol.get("reward"), dict) else {}
        out.append(EvalUnit(
            str(path), str(pol.get("path") or pol.get("algo") or "?"), rec.get("model_sha256"),
            rec.get("source"), None if score_units is None else [float(score_units[u])
                                                                  for u in idx],
            [float(ret_units[u]) for u in idx], _num(refs.get("random_return")),
            _num(refs.get("gt_return"))))
    return out


def _files_under(p: Path) -> list[Path]:
    out = []
    for root, dirs, files in os.walk(p):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        for f in sorted(files):
            if f.endswith((".json", ".h5")) and not f.startswith("."):
                out.append(Path(root) / f)
    return out


def load_inputs(paths: Iterable[str | os.PathLike]) -> Inputs:
    """Read and classify the given files and every file under the given folders.

    A file named explicitly must be one of the three kinds (else :class:`OprlError`); files
    found in folders that are something else (datasets, policies, pools...) are skipped."""
    from oprl_cli.formats.common import peek_kind

    inp = Inputs()
    names: dict = {}
    todo: list[tuple[Path, bool]] = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            todo += [(f, False) for f in _files_under(p)]
        elif p.exists():
            todo.append((p, True))
        else:
            raise OprlError(f"{p}: no such file or folder; pass result files (degradation "
                            "JSON, learn-reward summary.json, eval reports) or folders of them")
    seen = set()
    for f, explicit in todo:
        key = f.resolve()
        if key in seen:
            continue
        seen.add(key)
        what = _classify(f)
        if what is None:
            if explicit:
                raise FormatError(f, "is none of: an `oprl degradation` results file, a "
                                  "learn-reward summary.json, an eval report",
                                  "pass those files or the folders that hold them")
            inp.skipped.append(str(f))
            continue
        if what == "eval-report":
            inp.evals += _eval_units(f)
        else:
            obj = json.loads(f.read_text())
            if what == "degradation":
                inp.degradation.append((str(f), obj))
            else:
                inp.runs.append(_learn_run(f, obj, names))
    for path, obj in inp.degradation:
        obj["_name"] = _dataset_name(obj.get("dataset"), names)
    return inp


def _classify(f: Path) -> str | None:
    if f.suffix == ".json":
        try:
            return _kind_of_json(json.loads(f.read_text()))
        except (ValueError, UnicodeDecodeError, OSError):
            return None
    try:
        from oprl_cli.formats.common import peek_kind

        return "eval-report" if peek_kind(f) == "eval-report" else None
    except Exception:  # noqa: BLE001 - not an HDF5 file at all
        return None


# ---- statistics ------------------------------------------------------------------------------

def mean_se(values: Iterable[float]) -> dict:
    """``mean``, ``se`` (standard error; None for one value), ``iqm``, ``n``, ``values``."""
    from oprl_cli.rl.evaluate import iqm, standard_error

    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    if not v:
        return {"mean": None, "se": None, "iqm": None, "n": 0, "values": []}
    return {"mean": sum(v) / len(v), "se": standard_error(v), "iqm": iqm(v), "n": len(v),
            "values": v}


def _order(keys, order):
    return sorted(keys, key=lambda k: (order.index(k) if k in order else len(order), k))


# ---- the tables (pure functions of Inputs) ---------------------------------------------------

def degradation_table(inp: Inputs) -> list[dict]:
    """One row per (dataset, algorithm): GT / Avg / Zero / Random statistics and degradation %."""
    by: dict[tuple, tuple[str, dict]] = {}
    for path, obj in inp.degradation:
        key = (obj["_name"], str(obj.get("algo", "?")))
        if key in by:
            raise OprlError(f"{path}: a second degradation result for {key[0]} / {key[1]} "
                            f"(the first: {by[key][0]}); pass one of them")
        by[key] = (path, obj)
    rows = []
    for name in _order({k[0] for k in by}, DATASET_ORDER):
        for algo in _order({k[1] for k in by if k[0] == name}, ALGO_ORDER):
            path, obj = by[(name, algo)]
            t = obj["table"]
            row = {"dataset": name, "algo": algo, "seeds": obj.get("seeds"), "file": path}
            for c in ("gt", "avg", "zero"):
                row[c] = _cond(t.get(c) or {})
            row["random"] = _cond(obj.get("random") or {})
            row["degradation_pct"] = _num(obj.get("degradation_pct"))
            row["pct_denominator"] = obj.get("pct_denominator", "range")
            by_d = obj.get("degradation_pct_by") or {}
            row["degradation_pct_by"] = {str(k): _num(v) for k, v in by_d.items()} or \
                {row["pct_denominator"]: row["degradation_pct"]}
            rows.append(row)
    return rows


def _cond(st: dict) -> dict:
    return {"mean": _num(st.get("mean")), "se": _num(st.get("se")),
            "iqm": _num(st.get("iqm")), "success_rate": _num(st.get("success_rate")),
            "returns": st.get("returns") or st.get("units")}


def _index(inp: Inputs) -> dict[str, tuple[LearnRun, int]]:
    idx: dict[str, tuple[LearnRun, int]] = {}
    for run in inp.runs:
        for sha, r in run.models.items():
            if sha in idx and idx[sha][0].path != run.path:
                raise OprlError(f"{run.path}: its reward model is also the model of "
                                f"{idx[sha][0].path}; pass one copy of the run")
            idx[sha] = (run, r)
    return idx


def linked_evals(inp: Inputs, warn: Callable[[str], None] = lambda s: None
                 ) -> dict[tuple[str, int], EvalUnit]:
    """(learn-reward run path, round) -> its evaluated policy. Policies trained on a model of
    no given run are left out (with a ``warn``); so are policies of trivial rewards (the GT
    policy that sets the score's 100, say)."""
    idx = _index(inp)
    out: dict[tuple[str, int], EvalUnit] = {}
    for ev in inp.evals:
        if ev.model_sha256 is None:
            continue  # a policy trained on the GT or a trivial reward: a reference
        hit = idx.get(ev.model_sha256)
        if hit is None:
            warn(f"{ev.report}: {Path(ev.policy).name} was trained on a reward model of none of "
                 "the learn-reward runs given; left out")
            continue
        run, r = hit
        key = (run.path, r)
        if key in out:
            raise OprlError(f"{ev.report}: evaluates the same policy's reward model as "
                            f"{out[key].report} ({Path(run.path).parent}, round {r}); pass one "
                            "of the two reports")
        if ev.score is None:
            raise FormatError(ev.report, "was evaluated without --random-return and "
                              "--gt-return, so it has no normalised score",
                              "re-run `oprl eval` with both (the uniform random policy's and "
                              "the GT-reward policy's eval reports)")
        out[key] = ev
    return out


def _group_key(run: LearnRun) -> tuple:
    return (run.dataset, run.schedule)


def _schedule_text(s: tuple[int, int, int]) -> str:
    i, p, r = s
    return f"{i} + {r}x{p} = {i + r * p} labels"


def oprl_table(inp: Inputs, warn: Callable[[str], None] = lambda s: None) -> dict:
    """The OPRL table: per (dataset, schedule) row and acquisition column, mean ± SE over seeds
    of the paper's score of the policy trained on the final reward; plus the normalised-return
    curve per round where intermediate models were evaluated."""
    links = linked_evals(inp, warn)
    groups: dict[tuple, list[LearnRun]] = {}
    for run in inp.runs:
        groups.setdefault(_group_key(run), []).append(run)
    rows, curves = [], []
    acqs_all = _order({r.acquisition for r in inp.runs}, _acq_order())
    for key in sorted(groups, key=lambda k: (DATASET_ORDER.index(k[0]) if k[0] in DATASET_ORDER
                                             else len(DATASET_ORDER), k)):
        runs = groups[key]
        row = {"dataset": key[0], "initial": key[1][0], "per_round": key[1][1],
               "rounds": key[1][2], "labels": key[1][0] + key[1][1] * key[1][2],
               "cells": {}, "random_return": None, "gt_return": None}
        # the references per training seed (every acquisition's report of a seed carries the
        # same ones): their means are over seeds, whatever the number of policies per seed
        rr: dict[int, list] = {}
        gr: dict[int, list] = {}
        for acq in acqs_all:
            mine = sorted([r for r in runs if r.acquisition == acq], key=lambda r: r.seed)
            if not mine:
                continue
            per_seed, seeds, rets, reports = [], [], [], []
            for run in mine:
                ev = links.get((run.path, run.rounds))
                if ev is None:
                    continue
                per_seed.append(sum(ev.score) / len(ev.score))
                rets.append(sum(ev.returns) / len(ev.returns))
                seeds.append(run.seed)
                reports.append(ev.report)
                if ev.random_return is not None:
                    rr.setdefault(run.seed, []).append(ev.random_return)
                if ev.gt_return is not None:
                    gr.setdefault(run.seed, []).append(ev.gt_return)
            cell = mean_se(per_seed)
            cell.update(seeds=seeds, runs=len(mine), returns=rets, reports=reports,
                        by_seed=dict(zip(seeds, per_seed)))
            row["cells"][acq] = cell
            # normalised return vs labels, where models of earlier rounds were evaluated too
            pts = []
            for r in range(key[1][2] + 1):
                vals = [links[(run.path, r)] for run in mine if (run.path, r) in links]
                if vals:
                    st = mean_se(sum(v.score) / len(v.score) for v in vals)
                    st["labels"] = mine[0].labels_after(r)
                    st["round"] = r
                    pts.append(st)
            if len(pts) >= 2:
                curves.append({"dataset": key[0], "acquisition": acq, "schedule": list(key[1]),
                               "points": pts})
        rr = [sum(v) / len(v) for v in rr.values()]
        gr = [sum(v) / len(v) for v in gr.values()]
        row["random_return"] = mean_se(rr)["mean"] if rr else None
        row["gt_return"] = mean_se(gr)["mean"] if gr else None
        rows.append(row)
    return {"acquisitions": acqs_all, "rows": rows, "return_curves": curves}


def accuracy_table(inp: Inputs) -> list[dict]:
    """Held-out accuracy after each round: per (dataset, schedule, acquisition), mean ± SE over
    seeds, indexed by the number of labels."""
    groups: dict[tuple, list[LearnRun]] = {}
    for run in inp.runs:
        groups.setdefault(_group_key(run) + (run.acquisition,), []).append(run)
    acq_order = _acq_order()
    keys = sorted(groups, key=lambda k: (
        DATASET_ORDER.index(k[0]) if k[0] in DATASET_ORDER else len(DATASET_ORDER), k[0], k[1],
        acq_order.index(k[2]) if k[2] in acq_order else len(acq_order), k[2]))
    out = []
    for key in keys:
        runs = sorted(groups[key], key=lambda r: r.seed)
        pts = []
        for r in range(key[1][2] + 1):
            by_seed = {run.seed: h["heldout_accuracy"] for run in runs for h in run.history
                       if h["round"] == r}
            st = mean_se(by_seed.values())
            st.update(round=r, labels=runs[0].labels_after(r), by_seed=by_seed)
            pts.append(st)
        out.append({"dataset": key[0], "initial": key[1][0], "per_round": key[1][1],
                    "rounds": key[1][2], "acquisition": key[2],
                    "seeds": [r.seed for r in runs], "points": pts})
    return out


# ---- statistics (rliable; optional) ------------------------------------------------------------

def add_statistics(opr: dict, acc: list[dict], reps: int | None = None, seed: int = 0,
                   curves: bool = True) -> None:
    """Add rliable's statistics to the tables in place (:mod:`oprl_cli.tables.stats`).

    Accuracy rows: each point's ``boot`` (IQM and its stratified-bootstrap 95 % interval, with
    ``curves``; always for the last point) and the row's ``vs_random`` at the last point
    (probability of improvement over the Random row of the same dataset and schedule, and the
    paired per-seed differences). OPRL cells: ``boot`` and ``vs_random`` likewise.
    Raises OprlError naming ``pip install 'oprl[stats]'`` when rliable is missing."""
    from oprl_cli.tables import stats

    stats.require_rliable()
    reps = reps or stats.DEFAULT_REPS
    rand: dict[tuple, dict] = {}
    for r in acc:
        if r["acquisition"] == "random":
            rand[(r["dataset"], r["initial"], r["per_round"], r["rounds"])] = r
    for r in acc:
        pts = r["points"]
        for i, pt in enumerate(pts):
            if curves or i == len(pts) - 1:
                pt["boot"] = stats.iqm_interval(pt["by_seed"].values(), reps, seed)
        base = rand.get((r["dataset"], r["initial"], r["per_round"], r["rounds"]))
        r["vs_random"] = None
        if base is not None and base is not r:
            r["vs_random"] = stats.improvement(pts[-1]["by_seed"], base["points"][-1]["by_seed"],
                                               reps, seed)
    for row in opr["rows"]:
        base = row["cells"].get("random")
        for a, c in row["cells"].items():
            c["boot"] = stats.iqm_interval(c["by_seed"].values(), reps, seed)
            c["vs_random"] = None if base is None or a == "random" else \
                stats.improvement(c["by_seed"], base["by_seed"], reps, seed)


def markdown_statistics(rows: list[tuple[str, dict | None, dict | None, dict]], what: str,
                        digits: int) -> str:
    """Rows ``(acquisition, boot, vs_random, mean_se)`` as a markdown table."""
    from oprl_cli.tables.stats import fmt_interval, fmt_paired, fmt_poi

    body = [[acq_name(a) + f" (n={st.get('n', 0)})", fmt_interval(b, digits=digits),
             pm(st, digits), fmt_poi(v), fmt_paired(v, digits)] for a, b, v, st in rows]
    return _md_table(["Acquisition", f"IQM {what} [95 % CI]", "mean ± SE",
                      "P(improvement over Random) [95 % CI]",
                      "paired diff. vs Random [95 % CI], W/T/L"], body)


STATS_NOTE = ("IQM: interquartile mean over seeds (rliable's, trimming floor(n/4) seeds from "
              "each end) with its stratified-bootstrap 95 % interval; P(improvement): rliable's "
              "probability that a seed of the acquisition beats a seed of Random (Mann-Whitney, "
              "ties half) with its bootstrap interval, * when the interval lies above 0.5; paired "
              "diff.: mean over the seeds both have of (acquisition - Random) on the same seed "
              "(same pool, held-out pairs and initial pairs), its percentile bootstrap interval "
              "over seeds, and wins / ties / losses.")


# ---- formatting ------------------------------------------------------------------------------

def pm(st: dict | None, digits: int = 1) -> str:
    """``mean ± se`` (just the mean for one value; ``-`` for none)."""
    if not st or st.get("mean") is None:
        return "-"
    m, se = st["mean"], st.get("se")
    return f"{m:.{digits}f} ± {se:.{digits}f}" if se is not None else f"{m:.{digits}f}"


def acq_name(a: str) -> str:
    base, _, tb = a.partition("/")
    return ACQ_NAMES.get(base, base) + (f" ({tb} ties)" if tb else "")


def _acq_order() -> list[str]:
    return [a + t for a in ACQ_NAMES for t in ("", "/first", "/random", "/soft")]


def _md_table(header: list[str], rows: list[list[str]], align: list[str] | None = None) -> str:
    align = align or ["l"] + ["r"] * (len(header) - 1)
    sep = ["---:" if a == "r" else ":---" for a in align]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(sep) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


DENOM_TEXT = {"range": "GT - min(Avg, Zero, Random)", "abs-gt": "|GT|"}


def markdown_degradation(rows: list[dict]) -> str:
    denoms = _order({d for r in rows for d in r["degradation_pct_by"]}, list(DENOM_TEXT))
    header = ["Task", "Algo", "GT", "Avg", "Zero", "Random"] + \
        [f"Degr. % ({'abs(GT)' if d == 'abs-gt' else d})" for d in denoms]
    body = []
    for r in rows:
        body.append([r["dataset"], r["algo"].upper(), pm(r["gt"]), pm(r["avg"]), pm(r["zero"]),
                     pm(r["random"])] + [_f(r["degradation_pct_by"].get(d)) for d in denoms])
    seeds = sorted({r["seeds"] for r in rows if r.get("seeds") is not None})
    note = ("Mean ± SE of the ground-truth return over " +
            (", ".join(str(s) for s in seeds) if seeds else "?") + " training seeds per "
            "reward (Random: over evaluation seeds). Degr. % = max(GT - max(Avg, Zero, Random), "
            "0) / D x 100 with D = " + "; ".join(f"{DENOM_TEXT.get(d, d)} ({d})"
                                                for d in denoms) + ".")
    return "## Reward degradation\n\n" + _md_table(header, body) + "\n\n" + note + "\n"


def _f(x, digits=1) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def markdown_oprl(t: dict) -> str:
    acqs = t["acquisitions"]
    header = ["Dataset", "Labels"] + [acq_name(a) for a in acqs] + ["R uniform-random policy",
                                                                   "R GT-reward policy"]
    body, iqm_body = [], []
    for r in t["rows"]:
        lab = f"{r['initial']} + {r['rounds']}x{r['per_round']} = {r['labels']}"
        cells = [r["cells"].get(a) for a in acqs]
        body.append([r["dataset"], lab] + [pm(c) + (f" (n={c['n']})" if c and c["n"] else "")
                                           for c in cells] +
                    [_f(r["random_return"], 2), _f(r["gt_return"], 2)])
        iqm_body.append([r["dataset"], lab] + [_f(c.get("iqm") if c else None) for c in cells])
    stat = []
    for r in t["rows"]:
        if not any("boot" in c for c in r["cells"].values()):
            continue
        lab = f"{r['initial']} + {r['rounds']}x{r['per_round']} = {r['labels']}"
        stat.append(f"### {r['dataset']}, {lab} labels: statistics\n\n" + markdown_statistics(
            [(a, r["cells"][a].get("boot"), r["cells"][a].get("vs_random"), r["cells"][a])
             for a in acqs if a in r["cells"]], "score", 1) + "\n")
    if stat:
        stat.append(STATS_NOTE + "\n")
    return ("## OPRL: normalised return of the policy trained on the learned reward\n\n" +
            _md_table(header, body) + "\n\nMean ± SE over training seeds (n) of the paper's "
            "score 100 (R - R_random) / (R_GT - R_random): the uniform random policy is 0, the "
            "policy trained on the ground-truth reward with the same algorithm and budget is "
            "100. The last two columns are those references' raw returns (mean over seeds).\n\n"
            "### Interquartile mean over seeds\n\n" +
            _md_table(["Dataset", "Labels"] + [acq_name(a) for a in acqs], iqm_body) + "\n" +
            ("\n" + "\n".join(stat) if stat else ""))


def markdown_accuracy(rows: list[dict]) -> str:
    parts = ["## Held-out preference accuracy after each round\n"]
    by: dict[tuple, list[dict]] = {}
    for r in rows:
        by.setdefault((r["dataset"], r["initial"], r["per_round"], r["rounds"]), []).append(r)
    for (ds, i, p, n), rs in by.items():
        labels = [pt["labels"] for pt in rs[0]["points"]]
        header = ["Acquisition"] + [str(x) for x in labels]
        body = [[acq_name(r["acquisition"]) + f" (n={len(r['seeds'])})"] +
                [pm(pt, 3) for pt in r["points"]] for r in rs]
        parts.append(f"### {ds}: {i} initial + {n} rounds of {p} (columns: labels)\n\n" +
                     _md_table(header, body) + "\n")
        if any("boot" in r["points"][-1] for r in rs):
            parts.append(f"#### {ds}: held-out accuracy after {labels[-1]} labels, statistics"
                         "\n\n" + markdown_statistics(
                             [(r["acquisition"], r["points"][-1].get("boot"), r.get("vs_random"),
                               r["points"][-1]) for r in rs], "accuracy", 3) + "\n\n" +
                         STATS_NOTE + "\n")
    parts.append("Mean ± SE over seeds of the reward model's accuracy on the pool's held-out "
                 "pairs (against the teacher's reward).\n")
    return "\n".join(parts)


def csv_rows(kind: str, data) -> tuple[list[str], list[list]]:
    """Long-format rows of a table: header and rows (numbers unformatted)."""
    if kind == "degradation":
        h = ["dataset", "algo", "seeds", "gt_mean", "gt_se", "avg_mean", "avg_se", "zero_mean",
             "zero_se", "random_mean", "random_se", "degradation_pct", "pct_denominator",
             "degradation_pct_range", "degradation_pct_abs_gt"]
        return h, [[r["dataset"], r["algo"], r["seeds"]] +
                   [r[c][s] for c in ("gt", "avg", "zero", "random") for s in ("mean", "se")] +
                   [r["degradation_pct"], r["pct_denominator"],
                    r["degradation_pct_by"].get("range"), r["degradation_pct_by"].get("abs-gt")]
                   for r in data]
    if kind == "oprl":
        h = ["dataset", "initial", "per_round", "rounds", "labels", "acquisition", "n", "mean",
             "se", "iqm", "seeds", "scores", "random_return", "gt_return"]
        out = []
        for r in data["rows"]:
            for a in data["acquisitions"]:
                c = r["cells"].get(a)
                if c is None:
                    continue
                out.append([r["dataset"], r["initial"], r["per_round"], r["rounds"],
                            r["labels"], a, c["n"], c["mean"], c["se"], c["iqm"],
                            " ".join(str(s) for s in c["seeds"]),
                            " ".join(f"{v:.6g}" for v in c["values"]), r["random_return"],
                            r["gt_return"]])
        return h, out
    h = ["dataset", "initial", "per_round", "rounds", "acquisition", "round", "labels", "n",
         "mean", "se"]
    return h, [[r["dataset"], r["initial"], r["per_round"], r["rounds"], r["acquisition"],
                pt["round"], pt["labels"], pt["n"], pt["mean"], pt["se"]]
               for r in data for pt in r["points"]]


# ---- writing ---------------------------------------------------------------------------------

@dataclass
class TablesResult:
    degradation: list[dict]
    oprl: dict
    accuracy: list[dict]
    files: list[Path]
    markdown: str
    path: Path | None  # the combined markdown file


def _slug(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in s)


def accuracy_series(r: dict, boot: bool):
    """One accuracy row as a plot series: IQM with its bootstrap band when ``boot``, else mean
    ± SE."""
    from oprl_cli.tables.plot import Series

    pts = r["points"]
    lab = f"{acq_name(r['acquisition'])} (n={len(r['seeds'])})"
    x = [pt["labels"] for pt in pts]
    if boot:
        return Series(lab, x, [pt["boot"]["iqm"] for pt in pts],
                      lo=[pt["boot"]["lo"] for pt in pts], hi=[pt["boot"]["hi"] for pt in pts])
    return Series(lab, x, [pt["mean"] for pt in pts], [pt["se"] for pt in pts])


def plots(t_oprl: dict, acc: list[dict], out: Path) -> list[Path]:
    """Learning curves as PNGs: held-out accuracy vs labels per dataset (and schedule), and
    normalised return vs labels where earlier rounds' models were evaluated."""
    from oprl_cli.tables.plot import Series, line_plot

    files = []
    by: dict[tuple, list[dict]] = {}
    for r in acc:
        by.setdefault((r["dataset"], r["initial"], r["per_round"], r["rounds"]), []).append(r)
    multi = {k[0] for k in by if sum(1 for j in by if j[0] == k[0]) > 1}
    for (ds, i, p, n), rs in by.items():
        boot = all("boot" in pt for r in rs for pt in r["points"])
        ser = [accuracy_series(r, boot) for r in rs]
        if not any(pt["mean"] is not None for r in rs for pt in r["points"]):
            continue
        name = f"accuracy-{_slug(ds)}" + (f"-{i}-{p}x{n}" if ds in multi else "") + ".png"
        files.append(line_plot(ser, out / name, title=f"{ds}: held-out accuracy",
                               xlabel="labels", ylabel="held-out accuracy (IQM, bootstrap 95 % "
                               "band)" if boot else "held-out accuracy (mean ± SE)"))
    cby: dict[tuple, list[dict]] = {}
    for c in t_oprl["return_curves"]:
        cby.setdefault((c["dataset"], tuple(c["schedule"])), []).append(c)
    cmulti = {k[0] for k in cby if sum(1 for j in cby if j[0] == k[0]) > 1}
    for (ds, sch), cs in cby.items():
        ser = [Series(acq_name(c["acquisition"]), [pt["labels"] for pt in c["points"]],
                      [pt["mean"] for pt in c["points"]], [pt["se"] for pt in c["points"]])
               for c in cs]
        name = f"return-{_slug(ds)}" + (f"-{sch[0]}-{sch[1]}x{sch[2]}" if ds in cmulti
                                        else "") + ".png"
        files.append(line_plot(ser, out / name, title=f"{ds}: normalised return",
                               xlabel="labels", ylabel="score (random 0, GT policy 100)",
                               hlines=[(100.0, "GT-reward policy"), (0.0, "random policy")]))
    return files


def build_tables(inp: Inputs, warn: Callable[[str], None] = lambda s: None,
                 stats: bool | None = None, reps: int | None = None
                 ) -> tuple[list[dict], dict, list[dict], str]:
    """The tables and their markdown. ``stats``: True adds rliable's statistics
    (:func:`add_statistics`; OprlError when rliable is missing), False leaves them out, None
    adds them when rliable imports (else a ``warn`` naming the extra)."""
    deg = degradation_table(inp)
    opr = oprl_table(inp, warn)
    acc = accuracy_table(inp)
    if stats is not False and (acc or opr["rows"]):
        try:
            add_statistics(opr, acc, reps)
        except OprlError as e:
            if stats:
                raise
            warn(f"no IQM, bootstrap intervals or probability of improvement: {e}")
    md = []
    if deg:
        md.append(markdown_degradation(deg))
    if opr["rows"]:
        md.append(markdown_oprl(opr))
    if acc:
        md.append(markdown_accuracy(acc))
    return deg, opr, acc, "\n".join(md)


def write_tables(inputs: Iterable[str | os.PathLike], out_dir: str | os.PathLike, *,
                 make_plots: bool = True, force: bool = False,
                 warn: Callable[[str], None] = lambda s: None, stats: bool | None = None,
                 reps: int | None = None) -> TablesResult:
    """Read ``inputs`` and write into ``out_dir``: ``tables.md`` (every table), and per table
    ``degradation``, ``oprl``, ``accuracy`` ``.md`` / ``.json`` / ``.csv``; PNG learning curves
    unless ``make_plots`` is False."""
    import csv
    import io

    from oprl_cli.formats.common import jsonable
    from oprl_cli.formats.common import atomic_path

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise OprlError(f"{out}: exists and is not a folder; pass another -o")
    main = out / "tables.md"
    if main.exists() and not force:
        raise OprlError(f"{main}: already exists; pass --force to overwrite it or choose "
                        "another -o")
    inp = load_inputs(inputs)
    deg, opr, acc, md = build_tables(inp, warn, stats, reps)
    if not (deg or opr["rows"] or acc):
        raise OprlError("no results found in the inputs (degradation JSON, learn-reward "
                        "summary.json, eval reports); pass those files or their folders")
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []

    def put(name: str, text: str) -> None:
        with atomic_path(out / name) as tmp:
            tmp.write_text(text)
        files.append(out / name)

    def put_csv(name: str, kind: str, data) -> None:
        h, rows = csv_rows(kind, data)
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(h)
        for r in rows:
            w.writerow(["" if v is None else v for v in r])
        put(name, buf.getvalue())

    def put_json(name: str, obj) -> None:
        put(name, json.dumps(jsonable(obj), indent=1) + "\n")

    if deg:
        put("degradation.md", markdown_degradation(deg))
        put_json("degradation.json", {"rows": deg})
        put_csv("degradation.csv", "degradation", deg)
    if opr["rows"]:
        put("oprl.md", markdown_oprl(opr))
        put_json("oprl.json", opr)
        put_csv("oprl.csv", "oprl", opr)
    if acc:
        put("accuracy.md", markdown_accuracy(acc))
        put_json("accuracy.json", {"rows": acc})
        put_csv("accuracy.csv", "accuracy", acc)
    if make_plots:
        files += plots(opr, acc, out)
    put("tables.md", md)
    return TablesResult(deg, opr, acc, files, md, main)
