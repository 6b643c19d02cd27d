"""`oprl train-policy`: offline RL (an algorithm of the registry) on a dataset -> a policy file."""

from __future__ import annotations

import json
from typing import Annotated, Optional

import typer

from oprl_cli.cli.app import app
from oprl_cli.cli.common import (AlgorithmHelpCommand, DeviceOpt, ForceOpt, InputArg, JsonOpt,
                                 OutputOpt, ProgressLines, SeedOpt, TensorboardOpt, emit,
                                 log, parse_hidden, preset_opt, progress, read_input_path,
                                 training_length)
from oprl_cli.device import use_device
from oprl_cli.errors import OprlError
from oprl_cli.paths import checkpoint_path_for, derive_output
from oprl_cli.rl import get_algorithm
from oprl_cli.runs import TrainingScalars, scalars


def parse_sets(items: list[str] | None) -> dict:
    """``KEY=VALUE`` pairs; VALUE is JSON when it parses (numbers, true, [256, 256]), else text.
    ``hidden`` accepts ``256,256``."""
    out = {}
    for it in items or []:
        if "=" not in it:
            raise OprlError(f"--set {it}: expected KEY=VALUE, e.g. --set discount=0.98")
        k, v = it.split("=", 1)
        k = k.strip().replace("-", "_")
        v = v.strip()
        if "hidden" in k and "," in v and not v.startswith("["):
            v = "[" + v + "]"
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out


def format_metrics(m: dict) -> str:
    return " ".join(f"{k}={v:.3g}" for k, v in m.items())


@app.command("train-policy", cls=AlgorithmHelpCommand)
def train_policy_cmd(
    dataset: InputArg = None,
    algo: Annotated[str, typer.Option(
        "--algo", "-a", help="Offline RL algorithm: {algorithms} (awr is the paper's; "
        "{continuous_only}: continuous actions only), or an installed plugin's (entry points "
        "oprl.algorithms).")] = "awr",
    iterations: Annotated[Optional[int], typer.Option(
        "--iterations", help="Training length of an algorithm whose unit is the iteration "
        "(for AWR: each iteration runs critic_steps critic and actor_steps actor updates, "
        "TD(lambda) targets recomputed over the dataset). Default: the algorithm's "
        "default_length: {iteration_lengths}.")] = None,
    steps: Annotated[Optional[int], typer.Option(
        "--steps", help="Training length of an algorithm whose unit is the gradient step. "
        "Default: the algorithm's default_length: {step_lengths}.")] = None,
    hidden: Annotated[Optional[str], typer.Option(
        "--hidden", help="Hidden layer sizes of every network, e.g. 256,256 (its config's "
        "`hidden`, else `actor_hidden` and `critic_hidden`; defaults: {hidden}).")] = None,
    batch_size: Annotated[Optional[int], typer.Option("--batch-size", help="Batch size "
                                                       "(default: the config's).")] = None,
    sets: Annotated[Optional[list[str]], typer.Option(
        "--set", help="Any config field, KEY=VALUE, repeatable: e.g. --set temperature=0.5 "
        "--set critic_steps=200 (see the algorithm's config dataclass or the policy file's "
        "`config` attribute).")] = None,
    checkpoint_every: Annotated[Optional[int], typer.Option(
        "--checkpoint-every", help="Write a checkpoint every N iterations / steps (and at least "
        "every 5 minutes) beside the output as NAME.ckpt.h5; an interrupted run started again "
        "with the same arguments resumes from it. Default: {checkpoint_every}.")] = None,
    restart: Annotated[bool, typer.Option("--restart", help="Ignore (and replace) an existing "
                                          "checkpoint instead of resuming from it.")] = False,
    keep_checkpoint: Annotated[bool, typer.Option("--keep-checkpoint", help="Keep the "
                                                  "checkpoint after a finished run.")] = False,
    threads: Annotated[Optional[int], typer.Option(
        "--threads", help="torch threads (default: 1, which is fastest for these small "
        "networks).")] = None,
    output: OutputOpt = None,
    seed: SeedOpt = 0,
    force: ForceOpt = False,
    as_json: JsonOpt = False,
    device: DeviceOpt = "auto",
    preset: preset_opt("train-policy") = None,
    tensorboard: TensorboardOpt = None,
) -> None:
    """Train a policy offline on DATASET's rewards and write it as a policy file (weights +
    JSON config + shapes + dataset SHA-256 + evaluation env, HDF5)."""
    use_device(device)
    # lazy: the API imports the domain modules; `oprl --help` must not pay for them
    from oprl_cli import api

    algo_cls = get_algorithm(algo)  # one-line error listing the names when unknown
    total = training_length(algo_cls, iterations, steps)
    src = read_input_path(dataset, "dataset")
    h = None if hidden is None else list(parse_hidden(hidden))
    overrides, total = api.preset_training(preset, algo, src, parse_sets(sets), total)
    config = api.algorithm_config(algo_cls, overrides, hidden=h, batch_size=batch_size)
    total_units = algo_cls.default_length if total is None else total
    unit = algo_cls.unit
    out = derive_output(output, src, "policy", ".h5", force)
    ckpt = checkpoint_path_for(out)
    resuming = ckpt.exists() and not restart
    if resuming:
        log(f"resuming from checkpoint {ckpt}")
    lines = ProgressLines(algo, unit)  # stderr not a terminal: a line every 10 s, rate, ETA

    # a resumed run's scalars join its earlier ones; a fresh one replaces them
    with scalars(tensorboard, out, fresh=not resuming) as tb, \
            progress(transient=False, rate_unit="it" if unit == "iteration" else unit) as p:
        task = p.add_task(f"{algo} {unit}s", total=total_units, info="")
        tb_cb = TrainingScalars(tb, unit)

        def cb(done, tot, metrics):
            p.update(task, completed=done, info=format_metrics(metrics))
            tb_cb(done, tot, metrics)
            lines(done, tot, format_metrics(metrics))

        run = api.train_policy(src, algo_cls, out, length=total, config=config, seed=seed,
                               threads=threads, checkpoint_every=checkpoint_every,
                               restart=restart, keep_checkpoint=keep_checkpoint, force=force,
                               progress=cb)
    res, path = run.result, run.path
    log(f"{algo}: {res.units} {unit}s in {res.wall_s:.1f}s "
        f"({'resumed at ' + str(res.resumed_from) + ', ' if res.resumed_from else ''}"
        f"{res.threads} threads) -> {path}")
    emit(path, as_json, algo=algo, units=res.units, unit=unit, wall_s=round(res.wall_s, 3),
         metrics=res.metrics, resumed_from=res.resumed_from)
