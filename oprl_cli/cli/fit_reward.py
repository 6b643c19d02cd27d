"""`oprl fit-reward LABELS -o reward.h5`: fit a Bradley-Terry reward model to labels."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Optional

import typer

from oprl_cli.cli.app import app
from oprl_cli.cli.common import (DeviceOpt, ForceOpt, InputArg, JsonOpt, OutputOpt, SeedOpt, emit,
                                 log, parse_hidden, preset_opt, progress, read_input_path,
                                 TensorboardOpt)
from oprl_cli.device import use_device
from oprl_cli.paths import derive_output
from oprl_cli.reward.model import RewardConfig
from oprl_cli.runs import TrainingScalars, scalars


@app.command("fit-reward")
def fit_reward_cmd(
    ctx: typer.Context,
    labels: InputArg = None,
    output: OutputOpt = None,
    dataset: Annotated[Optional[str], typer.Option(
        "--dataset", help="Dataset the labels were given on (path or Minari id). Default: the "
        "one recorded in the labels file (found as recorded or beside the labels file); its "
        "SHA-256 must match the labels'.")] = None,
    kind: Annotated[Optional[str], typer.Option(
        "--kind", help="Uncertainty model: ensemble (members with different seeds) or dropout "
        "(one network, dropout on the last hidden layer, MC samples). Default ensemble, or the "
        "--init model's.")] = None,
    members: Annotated[Optional[int], typer.Option(
        "--members", help="Ensemble size. [default: 7]")] = None,
    hidden: Annotated[Optional[str], typer.Option(
        "--hidden", help="Hidden layer widths, comma-separated. [default: 512,256,128,64,32]")
    ] = None,
    use_actions: Annotated[Optional[bool], typer.Option(
        "--use-actions/--state-only", help="Reward of state-action pairs instead of states "
        "(the paper: states). [default: state-only]")] = None,
    dropout: Annotated[Optional[float], typer.Option(
        "--dropout", help="Drop probability on the last hidden layer (--kind dropout). "
        "[default: 0.5]")] = None,
    mc_samples: Annotated[Optional[int], typer.Option(
        "--mc-samples", help="MC-dropout posterior samples (--kind dropout). [default: 30]")
    ] = None,
    epochs: Annotated[Optional[int], typer.Option(
        "--epochs", help="Passes over the labelled pairs. Default: 5, or 1 with --init (the "
        "paper's 5 initial epochs, then 1 per round).")] = None,
    lr: Annotated[float, typer.Option("--lr", help="Adam learning rate.")] = 5e-5,
    batch_size: Annotated[int, typer.Option(
        "--batch-size", help="Labelled pairs per Adam step (each member draws its own); 1 is "
        "the paper's one step per pair.")] = RewardConfig.batch_size,
    normalize_inputs: Annotated[Optional[bool], typer.Option(
        "--normalize-inputs/--raw-inputs", help="Standardise the network's inputs with the "
        "dataset's per-feature mean and std (stored in the model), or feed them raw as the "
        "paper's code does. Default: standardised, or the --init model's.",
        show_default=False)] = None,
    bootstrap: Annotated[bool, typer.Option(
        "--bootstrap", help="Each ensemble member trains on its own bootstrap resample of the "
        "labelled pairs.")] = False,
    init: Annotated[Optional[Path], typer.Option(
        "--init", help="Warm-start from this reward model (its architecture and input "
        "statistics are kept).")] = None,
    pool: Annotated[Optional[Path], typer.Option(
        "--pool", help="Report held-out pairwise accuracy on this pool's held-out pairs "
        "against the dataset's ground-truth rewards.")] = None,
    seed: SeedOpt = 0,
    force: ForceOpt = False,
    json_: JsonOpt = False,
    device: DeviceOpt = "auto",
    preset: preset_opt("fit-reward") = None,
    tensorboard: TensorboardOpt = None,
) -> None:
    """Fit a Bradley-Terry reward model to preference labels.

    P(A better than B) = sigmoid(sum of r over A - sum of r over B); the loss is the
    cross-entropy against the labels (equal = 0.5, skipped labels are ignored). The default
    model is the paper's: an ensemble of 7 state-only MLPs 512-256-128-64-32-1 (ReLU), Adam
    lr 5e-5, all members trained at once, each with its own seed and its own shuffle of the
    pairs. LABELS omitted or '-' reads the labels path from stdin. Prints the model's path
    (or a JSON object with --json); the held-out accuracy (with --pool) and training metrics
    go to stderr.
    """
    use_device(device)
    from oprl_cli import api
    from oprl_cli.reward.model import load_reward_model

    labels_path = read_input_path(labels, "labels file")
    init_model = load_reward_model(init) if init is not None else None
    if init_model is not None and preset and \
            ctx.get_parameter_source("normalize_inputs").name != \
            "COMMANDLINE":
        normalize_inputs = None  # a preset's choice never contradicts the --init model's
    cfg = api.reward_config(init_model, init_ref=None if init is None else str(init),
                            kind=kind, members=members,
                            hidden=parse_hidden(hidden) if hidden else None,
                            use_actions=use_actions, dropout=dropout, mc_samples=mc_samples,
                            lr=lr, epochs=epochs, batch_size=batch_size, bootstrap=bootstrap,
                            normalize=normalize_inputs)
    output = derive_output(output, labels_path, "reward", force=force)  # names the run
    with scalars(tensorboard, output) as tb, progress() as p:
        task = p.add_task("fit-reward", total=cfg.epochs, info="")
        tb_cb = TrainingScalars(tb, "epoch")  # train/loss, speed/epochs_per_s

        def on_epoch(ep, loss):
            p.update(task, advance=1, info=f"loss {loss:.4f}")
            tb_cb(ep + 1, cfg.epochs, {"loss": loss})

        res = api.fit_reward(labels_path, output, dataset=dataset, config=cfg, init=init_model,
                             init_ref=None if init is None else str(init), pool=pool, seed=seed,
                             force=force, on_epoch=on_epoch)
        m = res.metrics
        tb.add_all({k: m[k] for k in ("final_loss", "train_accuracy", "heldout_accuracy")
                    if k in m}, cfg.epochs, "fit/")
        if m.get("fit_s"):
            tb.add("speed/steps_per_s", m["steps"] / m["fit_s"], cfg.epochs)
    model, metrics, out, ds_path = res.model, res.metrics, res.path, res.dataset_path
    pool, pool_via = res.heldout_pool, res.heldout_pool_via
    msg = (f"fit-reward: {model.describe()}; {metrics['pairs']} pairs "
           f"({metrics['equal_pairs']} equal), {cfg.epochs} epochs, train loss "
           f"{metrics['final_loss']:.4f}, train accuracy {metrics['train_accuracy']:.3f}")
    if "heldout_accuracy" in metrics:
        acc = metrics["heldout_accuracy"]
        where = "" if pool_via == "--pool" else f" of {pool} ({pool_via})"
        msg += (f"; held-out pairwise accuracy {acc:.3f} on {metrics['heldout_pairs']} "
                f"pairs{where}" if math.isfinite(acc) else "; no held-out pair has distinct ground-truth "
                "returns, so no held-out accuracy")
    log(msg + f" ({metrics['fit_s']:.2f} s)")
    from oprl_cli.formats.common import jsonable

    emit(out, json_, **jsonable(metrics), dataset=str(ds_path), labels=str(labels_path))
