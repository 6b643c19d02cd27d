"""`oprl relabel`: replace a dataset's rewards (learned model, zero, avg, random, gt)."""

from __future__ import annotations

from typing import Annotated

import typer

from oprl_cli.cli.app import app
from oprl_cli.cli.common import (DatasetOutputOpt, emit, ForceOpt, InputArg, JsonOpt, log,
                                 progress, read_input_path, SeedOpt)
from oprl_cli.paths import derive_output
from oprl_cli.cli.common import DeviceOpt, PrecisionOpt
from oprl_cli.device import use_device_lazily
from oprl_cli.reward.model import use_precision


@app.command("relabel")
def relabel_cmd(
    dataset: InputArg = None,
    reward: Annotated[str, typer.Option(
        "--reward", "-r", help="A reward-model file (its posterior-mean reward), or: zero (0 "
        "everywhere), avg (the dataset mean of the ground-truth reward), random (a randomly "
        "initialised reward network, seeded), gt (the ground truth; recomputed from the "
        "dataset's gt_reward when it was relabelled before), task:NAME (a task reward, e.g. "
        "task:orbit-ccw; see eval --task).")] = ...,
    normalize: Annotated[str, typer.Option(
        "--normalize", help="none | standard ((r - mean) / std over the dataset) | minmax "
        "((r - min) / (max - min)); a constant reward becomes 0 under standard and minmax.")]
        = "none",
    output: DatasetOutputOpt = None,
    seed: SeedOpt = 0,
    force: ForceOpt = False,
    as_json: JsonOpt = False,
    device: DeviceOpt = "auto",
    precision: PrecisionOpt = "float32",
) -> None:
    """Replace the rewards of DATASET; everything else (observations, actions, episode ends,
    infos, metadata) is kept. The output keeps the input's format (Minari folder or oprl HDF5;
    an -o ending in .h5 writes HDF5) and records in meta.reward what was done."""
    use_device_lazily(device)  # the CPU: torch is not imported unless needed
    use_precision(precision)
    from oprl_cli import api

    src = read_input_path(dataset, "dataset")
    with progress() as p:
        task = p.add_task(f"relabel ({reward})", total=None, info="")

        def cb(done, total):
            p.update(task, completed=done, total=total)

        res = api.relabel(src, reward, output, normalize=normalize, seed=seed, force=force,
                          progress=cb)
    path, new = res.path, res.dataset
    rec = new.meta["reward"]
    raw = rec.get("raw", {})
    log(f"relabelled {len(new):,} transitions with {rec['source']} "
        f"(raw mean {raw.get('mean', 0):.4g}, std {raw.get('std', 0):.4g}; normalize {normalize})"
        f" -> {path}")
    emit(path, as_json, reward=rec, steps=len(new))
