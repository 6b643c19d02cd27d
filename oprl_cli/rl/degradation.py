"""The paper's reward-degradation experiment (its Table 1).

For one dataset and algorithm: train ``seeds`` policies on each of the ground-truth (GT), the
average (Avg: the dataset mean of the GT reward everywhere) and the zero reward, evaluate each
with the ground-truth return, evaluate a uniform random policy, and compute

    degradation % = max(GT - max(Avg, Zero, Random), 0) / (GT - min(Avg, Zero, Random)) x 100

from the mean returns. A high value means that the trivial rewards do much worse than the true
one, so the task can tell good reward learning from bad.

The 3 x seeds trainings are independent: they run through an executor
(:mod:`oprl_cli.executors`: local worker processes, ``spawn`` start method, one torch thread
each; or Ray tasks). Each job keeps its policy file, checkpoint and result in the work
folder, so an interrupted experiment started again skips finished jobs and resumes unfinished
ones from their checkpoints.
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

CONDITIONS = ("gt", "avg", "zero")


def degradation_pct(gt: float, avg: float, zero: float, rand: float) -> float:
    """The paper's degradation percentage (0 when GT is not better than every baseline)."""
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
    from oprl_cli.executors import report

    report(key, done, total, metrics)


def run_job(job: Job, threads: int | None = 1) -> dict:
    """Train and evaluate one (condition, seed); reuses a finished result in the work folder."""
    from oprl_cli.formats.common import Provenance
    from oprl_cli.formats.dataset import read_dataset
    from oprl_cli.relabel import relabel
    from oprl_cli.rl.evaluate import evaluate, load_policy
    from oprl_cli.rl.train import checkpoint_path_for, save_policy, train

    wd = Path(job.work_dir)
    wd.mkdir(parents=True, exist_ok=True)
    res_path = wd / f"{job.key}.json"
    pol_path = wd / f"{job.key}.policy.h5"
    ident = job.identity()
    if res_path.exists():
        try:
            old = json.loads(res_path.read_text())
            if old.get("identity") == ident and pol_path.exists():
                old["reused"] = True
                return old
        except ValueError:
            pass
    t0 = time.perf_counter()
    ck = checkpoint_path_for(pol_path)
    _drop_stale_checkpoint(ck, wd / f"{job.key}.started.json", ident)
    ds = read_dataset(job.dataset)
    ds = relabel(ds, job.condition)
    res = train(ds, job.algo, config=job.config, total=job.total, seed=job.seed, threads=threads,
                checkpoint=ck, dataset_ref=job.dataset,
                dataset_sha256=job.dataset_sha256,
                progress=lambda d, t, m: _report(job.key, d, t, m), report_every_s=1.0)
    prov = Provenance(inputs={job.dataset: job.dataset_sha256}, seed=job.seed,
                      command=f"oprl degradation ({job.key})")
    save_policy(res, pol_path, prov)
    if ck.exists():
        ck.unlink()
    train_s = time.perf_counter() - t0
    rep = evaluate([load_policy(pol_path)], episodes=job.eval_episodes, seeds=[job.eval_seed],
                   max_steps=job.max_steps)
    out = {"identity": ident, "key": job.key, "condition": job.condition, "seed": job.seed,
           "policy": str(pol_path), "return": float(rep.returns.mean()),
           "episode_returns": [float(x) for x in rep.returns[0]],
           "success_rate": None if rep.success is None else float(rep.success.mean()),
           "reward": rep.reward, "train_wall_s": round(res.wall_s, 2),
           "wall_s": round(time.perf_counter() - t0, 2), "train_s": round(train_s, 2),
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


def _job_entry(job: Job) -> dict:
    return run_job(job, threads=1)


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

    def to_json(self) -> dict:
        return {"dataset": self.dataset, "algo": self.algo, "seeds": self.seeds,
                "table": self.table, "random": self.random,
                "degradation_pct": self.degradation_pct, "references": self.references,
                "jobs": self.jobs, "wall_s": self.wall_s}


def run_degradation(dataset: str, *, algo: str = "awr", seeds: int = 3, workers: int = 1,
                    config: dict | None = None, total: int | None = None,
                    eval_episodes: int = 10, max_steps: int | None = None,
                    work_dir: str | Path, progress: Callable | None = None,
                    executor=None) -> DegradationResult:
    """Run the experiment; ``progress(key, done, total, metrics)`` reports each job.

    ``executor`` (an :class:`oprl_cli.executors.Executor`; default: the local one with
    ``workers``) runs the independent trainings; each result is in the work folder as soon as
    its job finishes."""
    from oprl_cli.formats.dataset import dataset_sha256, evaluation_env_spec, read_dataset
    from oprl_cli.relabel import ground_truth_rewards
    from oprl_cli.rl.evaluate import evaluate, stats, uniform_policy
    from oprl_cli.rl.train import make_config, build
    from oprl_cli.rl.base import config_to_dict

    if seeds <= 0:
        raise OprlError(f"--seeds must be positive, got {seeds}")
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
    from oprl_cli.executors import LocalExecutor

    ex = executor if executor is not None else LocalExecutor(workers)
    results: list[dict] = []
    for r in ex.map(_job_entry, jobs, progress=progress, inline_fn=_job_inline):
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
    deg = degradation_pct(table["gt"]["mean"], table["avg"]["mean"], table["zero"]["mean"],
                          random_st["mean"])
    refs = {"d4rl_min": rand.references.get("d4rl_min"), "d4rl_max": rand.references.get("d4rl_max"),
            "reward": rand.reward, "episode_steps": rand.episode_steps}
    return DegradationResult(str(dataset), algo, seeds, table, random_st, deg, refs,
                             sorted(results, key=lambda r: r["key"]),
                             round(time.perf_counter() - t0, 1))


def _job_inline(job: Job) -> dict:
    return run_job(job, threads=None)  # in this process, with the training default
