"""`oprl degradation`: GT vs Avg vs Zero reward vs a random policy (the paper's Table 1)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Optional

from rich.table import Table
import typer

from oprl_cli.cli.app import app
from oprl_cli.cli.common import (AlgorithmHelpCommand, DeviceOpt, ExecutorOpt, ForceOpt, InputArg,
                                 JsonOpt, OutputOpt, RayAddressOpt, console, emit, log, preset_opt,
                                 progress, read_input_path, training_length, TensorboardOpt)
from oprl_cli.device import use_device
from oprl_cli.paths import derive_output
from oprl_cli.rl import get_algorithm
from oprl_cli.runs import SweepScalars


def _cell(st: dict) -> str:
    m, se = st.get("mean"), st.get("se")
    if m is None:
        return "-"
    return f"{m:.1f}±{se:.1f}" if se is not None else f"{m:.1f}"


def degradation_table(res) -> Table:
    name = Path(res.dataset).name
    t = Table(title=f"{res.algo.upper()}: mean±SE return over {res.seeds} seeds "
              f"(reward: {res.references.get('reward')})", title_justify="left",
              caption="Degr. % = max(GT - max(Avg, Zero, Random), 0) / " + (
                  "|GT|" if getattr(res, "pct_denominator", "range") == "abs-gt" else
                  "(GT - min(Avg, Zero, Random))") + " x 100", caption_justify="left")
    for col in ("task", "GT", "Avg", "Zero", "Random", "Degr. %"):
        t.add_column(col, justify="left" if col == "task" else "right", no_wrap=col != "task")
    t.add_row(name, _cell(res.table["gt"]), _cell(res.table["avg"]), _cell(res.table["zero"]),
              _cell(res.random), f"{res.degradation_pct:.1f}")
    if res.table["gt"].get("success_rate") is not None:
        def pct(x):
            return "-" if x is None else f"{100 * x:.0f}%"
        t.add_row("  success rate", pct(res.table["gt"]["success_rate"]),
                  pct(res.table["avg"]["success_rate"]), pct(res.table["zero"]["success_rate"]),
                  pct(res.random.get("success_rate")), "")
    return t


class SweepBar:
    """A sweep's progress on stderr, fed by its ``progress(key, done, total, metrics)``.

    On a terminal: a bar for the whole sweep (the units of every training still to train,
    with its ETA) above one bar per training (units done, rate, ETA, the latest metrics; its
    return once evaluated). Off a terminal (a log file, CI): a line per training at most every
    ``every_s`` seconds and when it is evaluated, with its rate and the sweep's ETA. A job
    reported only when finished (reused from the work folder, or run on Ray, which reports
    finished jobs only) counts as all its units at once.

    The rate is rich's estimate, shown in the info text; ``format_metrics`` formats metrics.
    """

    def __init__(self, p, jobs: int, length: int, unit: str, format_metrics,
                 every_s: float = 60.0):
        self.p, self.jobs, self.length, self.format = p, jobs, length, format_metrics
        self.unit = "it" if unit == "iteration" else unit
        self.every_s = every_s
        self.interactive = console.is_terminal
        self.all = p.add_task("all trainings", total=jobs * length, info="")
        self.tasks: dict[str, int] = {}
        self.totals: dict[str, int] = {}
        self.start: dict[str, int] = {}  # a resumed training's first report: not this run's
        self.done: dict[str, int] = {}
        self.finished: set[str] = set()
        self.last_log: dict[str, float] = {}

    def _speed(self, tid: int) -> float | None:
        return next((t.speed for t in self.p.tasks if t.id == tid), None)

    def _eta(self) -> str:
        left = next((t.time_remaining for t in self.p.tasks if t.id == self.all), None)
        return "-" if left is None else f"{left:.0f} s"

    def __call__(self, key: str, done: int, tot: int, metrics: dict) -> None:
        p = self.p
        evaluated = "return" in metrics and done == tot == 1
        if key not in self.tasks:
            self.totals[key] = self.length if evaluated else tot
            self.tasks[key] = p.add_task(key, total=self.totals[key], info="")
            if not evaluated:
                self.start[key] = done
                self.last_log[key] = p.get_time()  # a first line after every_s
        tid = self.tasks[key]
        if evaluated:
            self.finished.add(key)
            self.done[key] = self.length
            info = f"return {metrics['return']:.4g}"
            p.update(tid, completed=self.totals[key], info=info)
        else:
            self.done[key] = done
            self.totals[key] = tot
            p.update(tid, completed=done, total=tot)
            speed = self._speed(tid)
            info = ("" if speed is None else f"{speed:.3g} {self.unit}/s  ") + \
                self.format(metrics)
            p.update(tid, info=info)
        p.update(self.all, completed=sum(d - self.start.get(k, 0) for k, d in self.done.items()),
                 total=self.jobs * self.length - sum(self.start.values()),
                 info=f"{len(self.finished)}/{self.jobs} trainings done")
        if not self.interactive:
            now = p.get_time()
            if evaluated or now - self.last_log.get(key, 0.0) > self.every_s:
                what = info if evaluated else f"{self.unit} {done}/{tot} {info}"
                log(f"{key}: {what} ({len(self.finished)}/{self.jobs} trainings done, "
                    f"ETA {self._eta()})")
                self.last_log[key] = now


@app.command("degradation", cls=AlgorithmHelpCommand)
def degradation_cmd(
    dataset: InputArg = None,
    algo: Annotated[str, typer.Option("--algo", "-a", help="Offline RL algorithm: "
                                      "{algorithms} (awr is the paper's), or an installed "
                                      "plugin's.")] = "awr",
    seeds: Annotated[int, typer.Option("--seeds", help="Training seeds per reward (0..N-1); "
                                       "seed s is evaluated with evaluation seed s.")] = 3,
    workers: Annotated[Optional[int], typer.Option(
        "--workers", "-j", help="Parallel worker processes, one torch thread each (default: "
        "1 for AWR, whose trainings use two cores each (the actor phase in a worker process "
        "beside the critic phase); else one per CPU core; 1 trains in this process).")] = None,
    batch_runs: Annotated[int, typer.Option(
        "--batch-runs", help="AWR: trainings run as one batched model in one process, each "
        "with its own seed, data order, normaliser, optimiser, outputs and checkpoint (0 = "
        "all of a worker's jobs; 1 = one training per job). Other algorithms train one run "
        "per job.")] = 0,
    iterations: Annotated[Optional[int], typer.Option(
        "--iterations", help="Training length per training, for an algorithm whose unit is "
        "the iteration (default: its default_length: {iteration_lengths}).")] = None,
    steps: Annotated[Optional[int], typer.Option(
        "--steps", help="Training length per training, for an algorithm whose unit is the "
        "gradient step (default: its default_length: {step_lengths}).")] = None,
    sets: Annotated[Optional[list[str]], typer.Option(
        "--set", help="Algorithm config field KEY=VALUE (repeatable), e.g. --set "
        "actor_steps=500.")] = None,
    eval_episodes: Annotated[int, typer.Option("--eval-episodes", help="Evaluation episodes "
                                               "per trained policy (and per seed of the "
                                               "random policy).")] = 10,
    max_steps: Annotated[Optional[int], typer.Option(
        "--max-steps", help="Evaluation episode length (default: the dataset's).")] = None,
    work_dir: Annotated[Optional[Path], typer.Option(
        "--work-dir", help="Folder for the policies, checkpoints and per-job results (default: "
        "OUTPUT without .json + .runs). Finished jobs found there are reused.")] = None,
    executor: ExecutorOpt = "local",
    ray_address: RayAddressOpt = None,
    output: OutputOpt = None,
    force: ForceOpt = False,
    as_json: JsonOpt = False,
    device: DeviceOpt = "auto",
    pct_denominator: Annotated[str, typer.Option(
        "--pct-denominator", help="Denominator of the degradation %: range (GT - min(Avg, "
        "Zero, Random), the paper's AWR table), abs-gt (|GT|, the paper's BCQ / BEAR / CQL "
        "tables) or paper (range for awr, abs-gt otherwise).")] = "range",
    preset: preset_opt("degradation") = None,
    tensorboard: TensorboardOpt = None,
) -> None:
    """Train on the GT, Avg and Zero rewards (SEEDS each, in parallel workers), evaluate each
    and a uniform random policy, and print the paper's table with the degradation %
    max(GT - max(Avg, Zero, Random), 0) / (GT - min(Avg, Zero, Random)) x 100. Writes a JSON
    results file."""
    use_device(device)
    from oprl_cli.cli.train_policy import format_metrics, parse_sets
    from oprl_cli import api
    from oprl_cli.executors import make_executor
    from oprl_cli.rl.degradation import CONDITIONS

    algo_cls = get_algorithm(algo)
    total = training_length(algo_cls, iterations, steps)
    src0 = read_input_path(dataset, "dataset")
    overrides, total = api.preset_training(preset, algo, src0, parse_sets(sets), total)
    if workers is None:
        from oprl_cli.rl.degradation import default_workers

        workers = default_workers(algo, batch_runs)
    ex = make_executor(executor, workers=workers, ray_address=ray_address)
    src = src0
    length = algo_cls.default_length if total is None else total
    # the results file api.degradation would choose, found here: it names the TensorBoard runs
    output = derive_output(output, src0, "degradation", ".json", force)
    t0 = time.perf_counter()
    with SweepScalars(tensorboard, output, algo_cls.unit, length) as tb, \
            progress(transient=False) as p:
        bar = SweepBar(p, len(CONDITIONS) * max(seeds, 0), length, algo_cls.unit,
                       format_metrics)

        def cb(key, done, tot, metrics):
            bar(key, done, tot, metrics)
            tb(key, done, tot, metrics)

        run = api.degradation(src, algo, output, seeds=seeds, workers=workers,
                              config=overrides, length=total, pct_denominator=pct_denominator,
                              eval_episodes=eval_episodes, max_steps=max_steps,
                              work_dir=work_dir, force=force, progress=cb, executor=ex,
                              batch_runs=batch_runs)
        res = run.result
        tb.summary({**{f"return/{c}": res.table[c]["mean"] for c in res.table},
                    "return/random": res.random["mean"], "degradation_pct": res.degradation_pct})
    res, out = run.result, run.path
    console.print(degradation_table(res))
    log(f"{len(res.jobs)} trainings in {time.perf_counter() - t0:.0f}s with {ex.describe()} "
        f"-> {out}")
    emit(out, as_json, degradation_pct=res.degradation_pct, table=res.table, random=res.random)
