"""Held-out pairwise accuracy of the acquisition functions x seeds (the paper's Table 9).

An acquisition may name its tie-break, ``ACQ@TIE`` (``ensem-dis@soft``; oprl_cli.reward.select):
its run folder is ``ACQ@TIE-seedS`` and its summary records the tie-break, so ``oprl table``
shows it as its own column. ``random~dropout`` is random queries on an MC-dropout model (the
control for the ``drop-*`` rows, whose model differs from Random's ensemble). A run whose ``summary.json`` exists already is read, not re-run
(``--resume``), so a sweep can be stopped and continued. ``examples/acquisition_bench.sh``
runs it on the three datasets of results/acquisition.md.

Runs ``oprl learn-reward``'s loop in this one process (the dataset is read once) for every
acquisition and seed: 5 random initial pairs, then 10 active rounds of 1 query (50-step
snippets), a rational oracle on the dataset's ground-truth reward, the paper's reward model and
schedule. For a given seed every acquisition sees the same pool, the same held-out pairs, the
same 5 initial pairs and the same initial model. Prints a markdown table (stdout) with the
accuracy after 5 and 10 active rounds, and writes every run's folder under --out.

    nice -n 10 python benchmarks/acquisition_table.py /work/data/maze2d-umaze \\
        --out /work/data/runs/acq-table

``--executor ray`` (or ``--workers N``) runs the (acquisition, seed) runs in parallel as Ray
tasks (or local processes) with the same numbers; each run's row is written when it finishes.

The same runs with the CLI, one at a time:
``oprl learn-reward DATASET --acq ACQ --seed S -o DIR`` (defaults: --initial 5 --per-round 1
--rounds 10 --batch-size 1).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from oprl_cli import runtime  # noqa: E402

runtime.configure()  # the process settings `oprl` chooses, before torch is imported

from oprl_cli.executors import EXECUTORS, make_executor  # noqa: E402
from oprl_cli.formats.common import Provenance  # noqa: E402
from oprl_cli.formats.dataset import dataset_sha256, read_dataset  # noqa: E402
from oprl_cli.formats.pool import write_pool  # noqa: E402
from oprl_cli.api import run_loop  # noqa: E402
from oprl_cli.reward.loop import LoopConfig, model_kind_for  # noqa: E402
from oprl_cli.reward.model import RewardConfig  # noqa: E402
from oprl_cli.reward.pool import PoolSpec, pool_for_dataset  # noqa: E402
from oprl_cli.reward.teachers import TeacherConfig  # noqa: E402

ACQS = ("random", "ensem-dis", "ensem-info", "drop-dis", "drop-info")
_DATASETS: dict = {}  # dataset path -> Dataset, read once per process


def run_one(job: dict) -> dict:
    """One (acquisition, seed) run of the loop; an executor job (oprl_cli.executors)."""
    from oprl_cli.formats.pool import read_pool

    t = time.perf_counter()
    done = Path(job["run_dir"]) / "summary.json"
    if job.get("resume") and done.exists():
        s = json.loads(done.read_text())
        return {"acq": job["label"], "seed": job["seed"],
                "accuracy": [h["heldout_accuracy"] for h in s["history"]], "wall_s": 0.0}
    ds = _DATASETS.get(job["dataset"])
    if ds is None:
        ds = _DATASETS[job["dataset"]] = read_dataset(job["dataset"])
    rcfg = RewardConfig(kind=model_kind_for(job["acq"], job.get("kind")),
                        batch_size=job["batch_size"])
    cfg = LoopConfig(acq=job["acq"], initial=job["initial"], rounds=job["rounds"],
                     per_round=job.get("per_round", 1),
                     epochs_initial=job["epochs_initial"], reward=rcfg,
                     teacher=TeacherConfig(reward=job["task"]), acq_beta=job["acq_beta"],
                     seed=job["seed"], tie_break=job.get("tie_break"))
    s = run_loop(ds, job["dataset"], read_pool(job["pool"]), Path(job["pool"]), cfg,
                 Path(job["run_dir"]))
    return {"acq": job["label"], "seed": job["seed"],
            "accuracy": [h["heldout_accuracy"] for h in s["history"]],
            "wall_s": time.perf_counter() - t}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--out", default="acq-table")
    ap.add_argument("--acqs", default=",".join(ACQS))
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--initial", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--per-round", type=int, default=1)
    ap.add_argument("--snippets", type=int, default=None, help="pool size (oprl's default)")
    ap.add_argument("--pairs", type=int, default=None)
    ap.add_argument("--heldout", type=int, default=None)
    ap.add_argument("--resume", action="store_true",
                    help="read runs whose summary.json exists instead of re-running them")
    ap.add_argument("--batch-size", type=int, default=1)
    ap.add_argument("--epochs-initial", type=int, default=5)
    ap.add_argument("--acq-beta", type=float, default=None,
                    help="information-gain temperature (default: the model's beta, 1)")
    ap.add_argument("--task", default="gt")
    ap.add_argument("--executor", default="local", choices=EXECUTORS,
                    help="where the runs go: local (--workers processes; 1 = this process) "
                    "or ray (Ray tasks; pip install 'oprl[ray]')")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--ray-address", default=None,
                    help="with --executor ray: an existing cluster (default: start one here)")
    args = ap.parse_args()

    cmd = "python " + " ".join(sys.argv)
    print(f"# {cmd}", file=sys.stderr)
    t0 = time.perf_counter()
    ds = read_dataset(args.dataset)
    sha = dataset_sha256(args.dataset)
    print(f"read {args.dataset}: {len(ds)} steps in {time.perf_counter() - t0:.1f} s",
          file=sys.stderr)
    _DATASETS[args.dataset] = ds  # jobs run in this process reuse it
    acqs = args.acqs.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res: dict[str, dict[int, list[float]]] = {a: {} for a in acqs}
    jobs = []
    sizes = {k: getattr(args, k) for k in ("snippets", "pairs", "heldout")
             if getattr(args, k) is not None}
    # every seed's pools first (cheap), then the runs in order seed by seed: a stopped sweep
    # has whole seeds of every acquisition
    for seed in seeds:
        pool_path = out / f"pool-seed{seed}.h5"
        if not (args.resume and pool_path.exists()):
            pool = pool_for_dataset(ds, PoolSpec(seed=seed, **sizes), args.dataset, sha)
            write_pool(pool, pool_path, Provenance.make([args.dataset], seed=seed, command=cmd))
        for label in acqs:
            acq, _, tb = label.partition("@")
            acq, _, kind = acq.partition("~")  # random~dropout: random queries, dropout model
            jobs.append({"acq": acq, "label": label, "tie_break": tb or None,
                         "kind": kind or None,
                         "per_round": args.per_round, "resume": args.resume,
                         "seed": seed, "dataset": str(Path(args.dataset).resolve()
                                                                 if Path(args.dataset).exists()
                                                                 else args.dataset),
                         "pool": str(pool_path.resolve()), "run_dir": str(
                             (out / f"{label}-seed{seed}").resolve()),
                         "initial": args.initial, "rounds": args.rounds,
                         "epochs_initial": args.epochs_initial, "batch_size": args.batch_size,
                         "task": args.task, "acq_beta": args.acq_beta})
    ex = make_executor(args.executor, workers=args.workers, ray_address=args.ray_address)
    print(f"{len(jobs)} runs on {ex.describe()}", file=sys.stderr)
    for r in ex.map(run_one, jobs):  # each result is written as its run finishes
        res[r["acq"]][r["seed"]] = r["accuracy"]
        print(f"{r['acq']:10s} seed {r['seed']}: " + " ".join(f"{a:.3f}" for a in r["accuracy"])
              + f"  ({r['wall_s']:.0f} s)", file=sys.stderr, flush=True)
        (out / "table.json").write_text(json.dumps({"command": cmd, "accuracy": res}, indent=1))
    mid = min(5, args.rounds)
    lines = [f"Held-out pairwise accuracy on {args.dataset} ({len(ds)} steps), "
             f"{args.initial} initial + {args.rounds} active queries; cells: after {mid} / "
             f"{args.rounds} active rounds", "",
             "| acquisition | " + " | ".join(f"seed {s}" for s in seeds) + " | mean |",
             "|---|" + "---|" * (len(seeds) + 1)]
    for a in acqs:
        cells = [f"{res[a][s][mid]:.3f} / {res[a][s][-1]:.3f}" for s in seeds]
        m5 = np.mean([res[a][s][mid] for s in seeds])
        m10 = np.mean([res[a][s][-1] for s in seeds])
        lines.append(f"| {a} | " + " | ".join(cells) + f" | {m5:.3f} / {m10:.3f} |")
    print("\n".join(lines))
    print(f"total {time.perf_counter() - t0:.0f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
