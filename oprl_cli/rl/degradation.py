"""The paper's reward-degradation experiment (its Table 1).

For one dataset and algorithm: train ``seeds`` policies on each of the ground-truth (GT), the
average (Avg: the dataset mean of the GT reward everywhere) and the zero reward, evaluate each
with the ground-truth return, evaluate a uniform random policy, and compute

    degradation % = max(GT - max(Avg, Zero, Random), 0) / (GT - min(Avg, Zero, Random)) x 100

from the mean returns (the paper's AWR table; its BCQ, BEAR and CQL tables divide by |GT|
instead: ``denominator="abs-gt"``). A high value means that the trivial rewards do much worse than the true
one, so the task can tell good reward learning from bad.

The 3 x seeds trainings are independent: they run through an executor
(:mod:`oprl_cli.executors`: local worker processes, ``spawn`` start method, one torch thread
each; or Ray tasks). Each job keeps its policy file, checkpoint and result in the work
folder, so an interrupted experiment started again skips finished jobs and resumes unfinished
ones from their checkpoints.

AWR jobs train ``batch_runs`` at a time as one batched model
(:func:`oprl_cli.rl.awr_batched.train_awr_batch`; default: all of a worker's jobs in one batch, one
worker, whose actor phase runs in a worker process beside its critic phase), each with the policy file, checkpoint
and result it would have alone. Only jobs whose checkpoints are at the same iteration share a
batch, so an interrupted batch resumes as one.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from oprl_cli.errors import OprlError
from oprl_cli.executors import LocalExecutor, report
from oprl_cli.formats.common import Provenance
from oprl_cli.formats.dataset import dataset_sha256, read_dataset
from oprl_cli.formats.dataset_type import evaluation_env_spec
from oprl_cli.formats.policy import read_policy
from oprl_cli.paths import checkpoint_path_for
from oprl_cli.relabelling import ground_truth_rewards, relabel
from oprl_cli.rl.evaluate import evaluate, load_policy, stats, uniform_policy

CONDITIONS = ("gt", "avg", "zero")


DENOMINATORS = ("range", "abs-gt", "paper")


def resolve_denominator(denominator: str, algo: str) -> str:
    """``range`` or ``abs-gt``; ``paper`` is the paper's per-table choice (AWR: range; its
    BCQ, BEAR and CQL tables: abs-gt)."""
    if denominator not in DENOMINATORS:
        raise OprlError(f"unknown --pct-denominator '{denominator}'; use one of "
                        f"{', '.join(DENOMINATORS)}")
    if denominator == "paper":
        return "range" if algo == "awr" else "abs-gt"
    return denominator


def degradation_pct(gt: float, avg: float, zero: float, rand: float,
                    denominator: str = "range") -> float:
    """The paper's degradation percentage (0 when GT is not better than every baseline):
    ``max(GT - max(others), 0)`` over ``GT - min(others)`` (``range``) or ``|GT|``
    (``abs-gt``)."""
    if denominator == "abs-gt":
        if gt == 0:
            return 0.0
        return max(gt - max(avg, zero, rand), 0.0) / abs(gt) * 100.0
    lo = min(avg, zero, rand)
    if gt - lo <= 0:
        return 0.0
    return max(gt - max(avg, zero, rand), 0.0) / (gt - lo) * 100.0


@dataclass
class Job:
    condition: str  # gt, avg or zero
    seed: int
    dataset: str
    dataset_sha256: str
    algo: str
    config: dict
    total: int | None
    eval_episodes: int
    eval_seed: int
    work_dir: str
    max_steps: int | None = None

    @property
    def key(self) -> str:
        return f"{self.condition}-s{self.seed}"

    def identity(self) -> dict:
        return {"dataset_sha256": self.dataset_sha256, "algo": self.algo, "config": self.config,
                "total": self.total, "seed": self.seed, "condition": self.condition,
                "eval_episodes": self.eval_episodes, "eval_seed": self.eval_seed,
                "max_steps": self.max_steps}


def _report(key: str, done: int, total: int, metrics: dict) -> None:
    report(key, done, total, metrics)


def _paths(job: Job) -> tuple[Path, Path]:
    """The job's result and policy files in the work folder."""
    wd = Path(job.work_dir)
    return wd / f"{job.key}.json", wd / f"{job.key}.policy.h5"


def finished(job: Job) -> dict | None:
    """The job's result in the work folder when it is there for this very job, else None."""
    res_path, pol_path = _paths(job)
    if res_path.exists():
        try:
            old = json.loads(res_path.read_text())
            if old.get("identity") == job.identity() and pol_path.exists():
                old["reused"] = True
                return old
        except ValueError:
            pass
    return None


def _prepare(job: Job) -> Path:
    """Make the work folder, drop a stale checkpoint; the job's checkpoint path."""
    wd = Path(job.work_dir)
    wd.mkdir(parents=True, exist_ok=True)
    ck = checkpoint_path_for(_paths(job)[1])
    _drop_stale_checkpoint(ck, wd / f"{job.key}.started.json", job.identity())
    return ck


def resume_point(job: Job) -> int:
    """The iteration / step of the job's (current) checkpoint; 0 without one."""
    ck = _prepare(job)
    if not ck.exists():
        return 0
    try:
        return int((read_policy(ck).checkpoint or {}).get("units", 0))
    except Exception:  # noqa: BLE001 - an unreadable checkpoint fails (clearly) when resumed
        return -1


def run_job(job: Job, threads: int | None = 1) -> dict:
    """Train and evaluate one (condition, seed); reuses a finished result in the work folder."""
    # lazy: torch (the API imports this module and must stay free of it)
    from oprl_cli.rl.train import train

    old = finished(job)
    if old is not None:
        return old
    t0 = time.perf_counter()
    ck = _prepare(job)
    ds = read_dataset(job.dataset)
    ds = relabel(ds, job.condition)
    res = train(ds, job.algo, config=job.config, total=job.total, seed=job.seed, threads=threads,
                checkpoint=ck, dataset_ref=job.dataset,
                dataset_sha256=job.dataset_sha256,
                progress=lambda d, t, m: _report(job.key, d, t, m), report_every_s=1.0)
    return _finish(job, res, time.perf_counter() - t0)


def run_batch(jobs: list[Job], threads: int | None = 1) -> list[dict]:
    """Train AWR jobs (one config and length, datasets of one size) as one batched model
    (:func:`oprl_cli.rl.awr_batched.train_awr_batch`: each run with its own seed, data order,
    normaliser, optimiser state, checkpoint), then save and evaluate each as :func:`run_job`
    does. Finished jobs are reused."""
    # lazy: torch (the API imports this module and must stay free of it)
    from oprl_cli.rl.awr_batched import train_awr_batch

    out: dict[str, dict] = {}
    todo = []
    for j in jobs:
        old = finished(j)
        if old is not None:
            out[j.key] = old
        else:
            todo.append(j)
    if todo:
        t0 = time.perf_counter()
        cks = [_prepare(j) for j in todo]
        base: dict[str, object] = {}
        dss = []
        for j in todo:
            if j.dataset not in base:
                base[j.dataset] = read_dataset(j.dataset)
            dss.append(relabel(base[j.dataset], j.condition))
        res = train_awr_batch(
            dss, [j.seed for j in todo], config=todo[0].config, total=todo[0].total,
            threads=threads, checkpoints=cks, dataset_refs=[j.dataset for j in todo],
            dataset_sha256s=[j.dataset_sha256 for j in todo],
            progress=lambda k, d, t, m: _report(todo[k].key, d, t, m), report_every_s=1.0)
        train_s = time.perf_counter() - t0
        del dss, base
        for j, r in zip(todo, res):
            out[j.key] = _finish(j, r, train_s, batch=len(todo))
    return [out[j.key] for j in jobs]


def _finish(job: Job, res, train_s: float, batch: int = 1) -> dict:
    """Save a trained job's policy, drop its checkpoint, evaluate it, write its result."""
    # lazy: torch (the API imports this module and must stay free of it)
    from oprl_cli.rl.train import save_policy
    res_path, pol_path = _paths(job)
    ident = job.identity()
    prov = Provenance(inputs={job.dataset: job.dataset_sha256}, seed=job.seed,
                      command=f"oprl degradation ({job.key})")
    save_policy(res, pol_path, prov)
    ck = checkpoint_path_for(pol_path)
    if ck.exists():
        ck.unlink()
    t_eval = time.perf_counter()
    rep = evaluate([load_policy(pol_path)], episodes=job.eval_episodes, seeds=[job.eval_seed],
                   max_steps=job.max_steps)
    out = {"identity": ident, "key": job.key, "condition": job.condition, "seed": job.seed,
           "policy": str(pol_path), "return": float(rep.returns.mean()),
           "episode_returns": [float(x) for x in rep.returns[0]],
           "success_rate": None if rep.success is None else float(rep.success.mean()),
           "reward": rep.reward, "train_wall_s": round(res.wall_s, 2),
           "wall_s": round(train_s + time.perf_counter() - t_eval, 2),
           "train_s": round(train_s, 2), "batch_runs": batch,
           "units": res.units, "resumed_from": res.resumed_from, "metrics": res.metrics}
    tmp = res_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(out, indent=1))
    os.replace(tmp, res_path)
    return out


def _drop_stale_checkpoint(ck: Path, started: Path, ident: dict) -> None:
    """A job's checkpoint resumes only the run that wrote it: when the job's identity (config,
    length, seed, dataset...) changed since it started, the old checkpoint is removed so that
    the job trains afresh. ``started`` records the identity of the run under way."""
    try:
        old = json.loads(started.read_text()) if started.exists() else None
    except ValueError:
        old = None
    if ck.exists() and old != ident:
        ck.unlink()
    if old != ident:
        tmp = started.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(ident, indent=1))
        os.replace(tmp, started)


def _job_entry(group: list[Job]) -> list[dict]:
    """One executor item: a single job, or a batch of AWR jobs trained together."""
    if len(group) == 1:
        return [run_job(group[0], threads=1)]
    return run_batch(group, threads=1)


def batches(jobs: list[Job], batch_runs: int, workers: int) -> list[list[Job]]:
    """The executor's items. AWR jobs (the batched engine trains AWR only) still to train are
    grouped by checkpoint iteration (an interrupted batch resumes as one), ``batch_runs`` at a
    time (0: as few batches as there are workers); finished jobs and other algorithms' jobs
    are one item each."""
    if not jobs or jobs[0].algo != "awr" or batch_runs == 1:
        return [[j] for j in jobs]
    done = [finished(j) is not None for j in jobs]  # each result file read once
    out = [[j] for j, d in zip(jobs, done) if d]
    todo = [j for j, d in zip(jobs, done) if not d]
    if not todo:
        return out
    k = batch_runs if batch_runs > 0 else -(-len(todo) // max(1, workers))
    by: dict[int, list[Job]] = {}
    for j in todo:
        by.setdefault(resume_point(j), []).append(j)
    for group in by.values():
        out += [group[i:i + k] for i in range(0, len(group), k)]
    return out


def default_workers(algo: str, batch_runs: int = 0) -> int:
    """Worker processes when none are asked for: one for AWR (batched or not, each training
    already uses two cores: its actor phase runs in a worker process beside its critic phase),
    else one per CPU core."""
    if algo == "awr":
        return 1
    return max(1, os.cpu_count() or 1)


@dataclass
class DegradationResult:
    dataset: str
    algo: str
    seeds: int
    table: dict  # condition -> {"mean", "se", "iqm", "returns", "success_rate"}
    random: dict
    degradation_pct: float
    references: dict
    jobs: list[dict] = field(default_factory=list)
    wall_s: float = 0.0
    pct_denominator: str = "range"
    #: the degradation % under each denominator (the chosen one is ``degradation_pct``)
    degradation_pct_by: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"dataset": self.dataset, "algo": self.algo, "seeds": self.seeds,
                "table": self.table, "random": self.random,
                "degradation_pct": self.degradation_pct,
                "pct_denominator": self.pct_denominator,
                "degradation_pct_by": self.degradation_pct_by, "references": self.references,
                "jobs": self.jobs, "wall_s": self.wall_s}


def run_degradation(dataset: str, *, algo: str = "awr", seeds: int = 3,
                    workers: int | None = 1, config: dict | None = None,
                    total: int | None = None, eval_episodes: int = 10,
                    max_steps: int | None = None, work_dir: str | Path,
                    progress: Callable | None = None, executor=None,
                    batch_runs: int = 0, pct_denominator: str = "range") -> DegradationResult:
    """Run the experiment; ``progress(key, done, total, metrics)`` reports each job.

    ``batch_runs`` (AWR): trainings per batched model (0: all of a worker's jobs; 1: one
    training per job, as before the batched engine). ``workers`` None: :func:`default_workers`.

    ``executor`` (an :class:`oprl_cli.executors.Executor`; default: the local one with
    ``workers``) runs the independent trainings; each result is in the work folder as soon as
    its job finishes."""
    # lazy: torch (the API imports this module and must stay free of it)
    from oprl_cli.rl.base import config_to_dict
    from oprl_cli.rl.train import build, make_config

    if seeds <= 0:
        raise OprlError(f"--seeds must be positive, got {seeds}")
    denom = resolve_denominator(pct_denominator, algo)
    if batch_runs < 0:
        raise OprlError(f"--batch-runs must be 0 (all of a worker's jobs) or positive, got "
                        f"{batch_runs}")
    if workers is None:
        workers = default_workers(algo, batch_runs)
    if workers <= 0:
        raise OprlError(f"--workers must be positive, got {workers}")
    t0 = time.perf_counter()
    ds = read_dataset(dataset)
    if not evaluation_env_spec(ds.meta):
        raise OprlError(f"{dataset}: records no evaluation environment (no eval_env_spec, nor "
                        "an env_spec to fall back on), so "
                        "policies cannot be evaluated; collect it with `oprl collect`")
    ground_truth_rewards(ds)  # fails early when the GT cannot be recovered
    cfg = make_config(algo, config)
    build(algo, ds, cfg)  # fails early for unsupported action spaces
    sha = dataset_sha256(dataset)
    cfg_d = config_to_dict(cfg)
    jobs = [Job(c, s, str(dataset), sha, algo, cfg_d, total, eval_episodes, s, str(work_dir),
                max_steps) for c in CONDITIONS for s in range(seeds)]
    rand = evaluate([uniform_policy(evaluation_env_spec(ds.meta), ds.meta)],
                    episodes=eval_episodes, seeds=list(range(seeds)), max_steps=max_steps)
    del ds
    ex = executor if executor is not None else LocalExecutor(workers)
    results: list[dict] = []
    groups = batches(jobs, batch_runs, getattr(ex, "workers", workers))
    for rs in ex.map(_job_entry, groups, progress=progress, inline_fn=_job_inline):
        for r in rs:
            results.append(r)
            if progress is not None:
                progress(r["key"], 1, 1, {"return": r["return"]})
    by = {c: [r for r in results if r["condition"] == c] for c in CONDITIONS}
    table = {}
    for c in CONDITIONS:
        rs = sorted(by[c], key=lambda r: r["seed"])
        rets = [r["return"] for r in rs]
        st = stats(rets)
        st["returns"] = rets
        succ = [r["success_rate"] for r in rs if r["success_rate"] is not None]
        st["success_rate"] = float(np.mean(succ)) if succ else None
        table[c] = st
    r_units = rand.returns.mean(axis=1)
    random_st = stats(r_units)
    random_st["success_rate"] = None if rand.success is None else float(rand.success.mean())
    means = (table["gt"]["mean"], table["avg"]["mean"], table["zero"]["mean"],
             random_st["mean"])
    pct_by = {d: degradation_pct(*means, denominator=d) for d in ("range", "abs-gt")}
    deg = pct_by[denom]
    refs = {"d4rl_min": rand.references.get("d4rl_min"), "d4rl_max": rand.references.get("d4rl_max"),
            "reward": rand.reward, "episode_steps": rand.episode_steps}
    return DegradationResult(str(dataset), algo, seeds, table, random_st, deg, refs,
                             sorted(results, key=lambda r: r["key"]),
                             round(time.perf_counter() - t0, 1), denom, pct_by)


def _job_inline(group: list[Job]) -> list[dict]:
    # in this process, with the training default threads
    if len(group) == 1:
        return [run_job(group[0], threads=None)]
    return run_batch(group, threads=None)
