"""`oprl learn-reward DATASET --acq ACQ`: the whole active loop in one process."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Optional

import typer

from oprl_cli.cli.app import app
from oprl_cli.cli.common import (DeviceOpt, ForceOpt, InputArg, JsonOpt, McMasksOpt, PrecisionOpt,
                                 SeedOpt, emit, log, parse_hidden, preset_opt, read_input_path,
                                 TensorboardOpt)
from oprl_cli.cli.label import (BetaOpt, EqualOpt, GammaOpt, MistakeOpt, SkipOpt, TaskOpt,
                                teacher_config)
from oprl_cli.cli.query import AcqOpt, TieBreakOpt
from oprl_cli.device import use_device
from oprl_cli.errors import OprlError
from oprl_cli.paths import derive_output
from oprl_cli.reward.model import RewardConfig, use_precision
from oprl_cli.reward.pool import DEFAULT_HELDOUT, DEFAULT_LENGTH, DEFAULT_PAIRS, DEFAULT_SNIPPETS
from oprl_cli.runs import scalars


@app.command("learn-reward")
def learn_reward_cmd(
    dataset: InputArg = None,
    acq: AcqOpt = "ensem-dis",
    initial: Annotated[int, typer.Option("--initial", help="Random pairs asked before the "
                                         "first fit.")] = 5,
    per_round: Annotated[int, typer.Option("--per-round", help="Queries per active round.")]
    = 1,
    rounds: Annotated[int, typer.Option("--rounds", help="Active rounds after the initial "
                                        "one.")] = 10,
    teacher: Annotated[str, typer.Option("--teacher", help="Who answers: 'oracle' (a simulated "
                                         "teacher with the knobs below).")] = "oracle",
    task: TaskOpt = "gt",
    beta: BetaOpt = math.inf,
    gamma: GammaOpt = 1.0,
    mistake: MistakeOpt = 0.0,
    skip_below: SkipOpt = None,
    equal_within: EqualOpt = None,
    kind: Annotated[Optional[str], typer.Option(
        "--kind", help="Reward model: ensemble or dropout [default: what --acq scores with; "
        "ensemble for random].", show_default=False)] = None,
    members: Annotated[int, typer.Option("--members", help="Ensemble members.")] = 7,
    hidden: Annotated[str, typer.Option("--hidden", help="Hidden layer widths, "
                                        "comma-separated.")] = "512,256,128,64,32",
    mc_samples: Annotated[int, typer.Option("--mc-samples", help="MC-dropout samples.")] = 30,
    lr: Annotated[float, typer.Option("--lr", help="Adam learning rate (paper: 5e-5).")] = 5e-5,
    batch_size: Annotated[int, typer.Option(
        "--batch-size", help=f"Labelled pairs per Adam step; fit-reward's default too. "
        f"{RewardConfig.batch_size} is one step per pair, as T-REX's code (on which the paper's "
        "is based) trains: it makes the paper's 5 + 1-per-round epoch schedule learn, where "
        "large batches would take a single step per epoch.")] = RewardConfig.batch_size,
    epochs_initial: Annotated[int, typer.Option(
        "--epochs-initial", help="Epochs of the first fit, on the initial pairs.")] = 5,
    epochs_round: Annotated[int, typer.Option(
        "--epochs-round", help="Epochs of each refit (warm-started from the last model).")] = 1,
    warm_start: Annotated[bool, typer.Option(
        "--warm-start/--no-warm-start", help="Refit from the previous model (paper) or from "
        "scratch with --epochs-initial.")] = True,
    acq_beta: Annotated[Optional[float], typer.Option(
        "--acq-beta", help="Bradley-Terry temperature of information gain [default: the "
        "reward model's beta].", show_default=False)] = None,
    budget_s: Annotated[Optional[float], typer.Option(
        "--budget-s", help="Anytime search budget per round, seconds.", show_default=False)]
    = None,
    mc_masks: McMasksOpt = "fixed",
    tie_break: TieBreakOpt = None,
    length: Annotated[int, typer.Option("--length", help="Snippet steps (when a pool is "
                                        "made).")] = DEFAULT_LENGTH,
    snippets: Annotated[int, typer.Option("--snippets", help="Candidate snippets (when a pool "
                                          "is made).")] = DEFAULT_SNIPPETS,
    pairs: Annotated[int, typer.Option("--pairs", help="Candidate pairs (when a pool is "
                                       "made).")] = DEFAULT_PAIRS,
    normalize_inputs: Annotated[bool, typer.Option(
        "--normalize-inputs/--raw-inputs", help="Standardise the reward network's inputs with "
        "the dataset's per-feature mean and std, or feed them raw as the paper's code "
        "does.")] = True,
    heldout: Annotated[int, typer.Option("--heldout", help="Held-out pairs (when a pool is "
                                         "made).")] = DEFAULT_HELDOUT,
    keep_models: Annotated[bool, typer.Option("--keep-models", help="Also write every "
                                              "round's model as reward-RR.h5.")] = False,
    output: Annotated[Optional[Path], typer.Option(
        "-o", "--output", help="Folder for pool.h5, queries-RR.h5, labels.h5, reward.h5 and "
        "summary.json. Default: beside the dataset, <stem>.learn-<acq>.", show_default=False)]
    = None,
    seed: SeedOpt = 0,
    force: ForceOpt = False,
    json_: JsonOpt = False,
    device: DeviceOpt = "auto",
    precision: PrecisionOpt = "auto",
    preset: preset_opt("learn-reward") = None,
    tensorboard: TensorboardOpt = None,
) -> None:
    """Active reward learning in one process: ask --initial random pairs, fit, then for each of
    --rounds rounds pick --per-round queries with --acq, have the teacher answer, and refit.

    Writes the same files as the separate commands (pool, query, label, fit-reward) would with
    seeds SEED (pool) and SEED+r (round r); examples/active_loop.sh is the same loop in shell.
    DATASET may also be a pool. Held-out pairwise accuracy (against the teacher's reward) goes
    to stderr after every round. Prints the final reward model's path (--json: the summary).
    """
    use_device(device)
    use_precision(precision)
    # lazy: the API imports the domain modules; `oprl --help` must not pay for them
    from oprl_cli import api
    from oprl_cli.reward.loop import LoopConfig, model_kind_for

    if teacher != "oracle":
        raise OprlError(f"unknown --teacher '{teacher}'; learn-reward supports: oracle")
    r_cfg = RewardConfig(kind=model_kind_for(acq, kind), members=members,
                         hidden=parse_hidden(hidden), mc_samples=mc_samples, lr=lr,
                         batch_size=batch_size, normalize=normalize_inputs).validate()
    cfg = LoopConfig(acq=acq, initial=initial, per_round=per_round, rounds=rounds,
                     epochs_initial=epochs_initial, epochs_round=epochs_round,
                     warm_start=warm_start, reward=r_cfg,
                     teacher=teacher_config(task, beta, gamma, mistake, skip_below, equal_within),
                     acq_beta=acq_beta, budget_s=budget_s, seed=seed, keep_models=keep_models,
                     mc_masks=mc_masks, tie_break=tie_break)
    src = read_input_path(dataset, "dataset or pool")
    # the folder api.learn_reward would choose, found here: it names the TensorBoard run
    output = derive_output(output, src, f"learn-{cfg.validate().acq}", ext="", force=force)
    with scalars(tensorboard, output) as tb:
        def on_round(row):  # step: the round; labels, accuracy, loss and times as scalars
            r = row["round"]
            tb.add_all({"heldout_accuracy": row["heldout_accuracy"], "labels": row["labels"],
                        "train_loss": row["train_loss"]}, r, "round/")
            tb.add_all({k: row[k] for k in ("select_s", "label_s", "fit_s")}, r, "time/")
            spent = row["select_s"] + row["label_s"] + row["fit_s"]
            if spent > 0:
                tb.add("speed/rounds_per_s", 1.0 / spent, r)
            tb.flush()

        res = api.learn_reward(src, output, config=cfg, length=length, snippets=snippets,
                               pairs=pairs, heldout=heldout, force=force, log=log,
                               on_round=on_round)
    summary, acc = res.summary, res.summary["final_heldout_accuracy"]
    log(f"final held-out accuracy {acc if acc is None else f'{acc:.3f}'} after "
        f"{summary['labels']} labels ({summary['seconds']:.1f} s) -> {res.folder}")
    if json_:
        emit(res.path, True, **{k: v for k, v in summary.items() if k != "reward"},
             folder=str(res.folder))
    else:
        emit(res.path)
