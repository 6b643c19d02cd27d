"""`oprl fit-reward LABELS -o reward.h5`: fit a Bradley-Terry reward model to labels."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Optional

import typer

from oprl_cli.cli.app import app
from oprl_cli.cli.common import (ForceOpt, InputArg, JsonOpt, OutputOpt, SeedOpt, derive_output,
                                 emit, log, progress, read_input_path)
from oprl_cli.errors import OprlError
from oprl_cli.reward.model import RewardConfig


def parse_hidden(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(t) for t in text.replace(" ", "").split(",") if t)
    except ValueError:
        sizes = ()
    if not sizes or any(s < 1 for s in sizes):
        raise OprlError(f"--hidden must be comma-separated positive widths like 512,256,128,64,32;"
                        f" got '{text}'")
    return sizes


@app.command("fit-reward")
def fit_reward_cmd(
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
    from oprl_cli.formats.common import Provenance
    from oprl_cli.formats.labels import read_labels
    from oprl_cli.reward.fit import fit_reward
    from oprl_cli.reward.model import load_reward_model, save_reward_model
    from oprl_cli.reward.pool import check_pool_dataset, load_dataset_checked

    labels_path = read_input_path(labels, "labels file")
    out = derive_output(output, labels_path, "reward", force=force)
    lab = read_labels(labels_path)
    if len(lab) == 0 or (lab.label == -1).all():
        raise OprlError(f"{labels_path}: holds no usable labels ({len(lab)} answers, "
                        f"{int((lab.label == -1).sum())} skipped); label some pairs first "
                        "(oprl label)")
    from oprl_cli.formats.dataset import dataset_hash_path, dataset_sha256, read_dataset

    if dataset is not None:
        ds_path = dataset
        ds = read_dataset(ds_path)
        if lab.dataset_sha256 and dataset_sha256(ds_path) != lab.dataset_sha256:
            raise OprlError(f"{labels_path}: labels are for another dataset ({lab.dataset}, "
                            f"SHA-256 {lab.dataset_sha256[:12]}...), not {ds_path}; pass the "
                            "dataset the labels were given on")
    else:
        ds, ds_path = load_dataset_checked(lab.dataset, lab.dataset_sha256, near=labels_path)

    init_model = None
    if init is not None:
        init_model = load_reward_model(init)
        given = {"kind": kind, "hidden": parse_hidden(hidden) if hidden else None,
                 "use_actions": use_actions, "dropout": dropout}
        if kind is not None and kind != init_model.config.kind:
            raise OprlError(f"--kind {kind} contradicts --init {init} (a "
                            f"{init_model.config.kind} model); drop --kind or --init")
        if members is not None and init_model.config.kind == "ensemble" and \
                members != init_model.config.members:
            raise OprlError(f"--members {members} contradicts --init {init} "
                            f"({init_model.config.members} members); drop one of them")
        for k in ("hidden", "use_actions", "dropout"):
            v = given[k]
            if v is not None and v != getattr(init_model.config, k):
                raise OprlError(f"--{k.replace('_', '-')} {v} contradicts --init {init} "
                                f"({k} {getattr(init_model.config, k)}); drop one of them")
        if init_model.obs_dim != ds.obs_dim:
            raise OprlError(f"{init}: model expects obs_dim {init_model.obs_dim}, dataset "
                            f"{ds_path} has {ds.obs_dim}; warm-start from a model of this "
                            "dataset")
        base = init_model.config
    else:
        base = RewardConfig()
    cfg = RewardConfig(
        kind=kind or base.kind,
        members=members if members is not None else base.members,
        hidden=parse_hidden(hidden) if hidden else base.hidden,
        use_actions=use_actions if use_actions is not None else base.use_actions,
        dropout=dropout if dropout is not None else base.dropout,
        mc_samples=mc_samples if mc_samples is not None else base.mc_samples,
        lr=lr, epochs=epochs if epochs is not None else (1 if init is not None else 5),
        batch_size=batch_size, beta=base.beta, bootstrap=bootstrap, normalize=base.normalize,
    ).validate()

    heldout = None
    pool_obj = None
    pool_via = "--pool"
    if pool is None:  # the labels' own pool, found through their provenance
        from oprl_cli.lineage import has_ground_truth_rewards, labels_pool

        found, pool_via = labels_pool(lab, labels_path)
        if found and has_ground_truth_rewards(ds) and _has_heldout(found):
            pool = Path(found)
    if pool is not None:
        from oprl_cli.formats.pool import read_pool

        pool_obj = read_pool(pool)
        if pool_obj.dataset_sha256 != lab.dataset_sha256:
            raise OprlError(f"{pool}: pool is for another dataset ({pool_obj.dataset}) than "
                            f"the labels ({lab.dataset}); pass the labels' pool")
        check_pool_dataset(pool_obj, ds, str(pool))
        if pool_obj.heldout.shape[0] == 0:
            raise OprlError(f"{pool}: pool has no held-out pairs; re-create it with held-out "
                            "pairs or drop --pool")
        heldout = pool_obj.pair_rows(heldout=True)

    with progress() as p:
        task = p.add_task("fit-reward", total=cfg.epochs, info="")

        def on_epoch(ep, loss):
            p.update(task, advance=1, info=f"loss {loss:.4f}")

        model, metrics = fit_reward(ds, lab, cfg, seed=seed, init=init_model, heldout=heldout,
                                    labels_path=labels_path, on_epoch=on_epoch)
    inputs = [labels_path, str(dataset_hash_path(ds_path))]
    if init is not None:
        inputs.append(str(init))
    if pool is not None:
        inputs.append(str(pool))
    prov = Provenance.make(inputs=inputs, seed=seed)
    if pool is not None:
        metrics.update(heldout_pool=str(pool), heldout_pool_via=pool_via)
    save_reward_model(model, out, prov, metrics=metrics, extra={"dataset": str(ds_path),
                                               "dataset_sha256": lab.dataset_sha256,
                                               "labels": str(labels_path)})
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
    clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
             for k, v in metrics.items()}
    emit(out, json_, **clean, dataset=str(ds_path), labels=str(labels_path))


def _has_heldout(pool_path: str) -> bool:
    from oprl_cli.formats.pool import read_pool

    try:
        return read_pool(pool_path).heldout.shape[0] > 0
    except OprlError:
        return False
