"""`oprl reward-map DATASET --model M --task T [--policy P ...]`: learned vs true reward, a PNG."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from oprl_cli.cli.app import app
from oprl_cli.cli.common import (ForceOpt, InputArg, JsonOpt, OutputOpt, SeedOpt, builtin_names,
                                 emit, log, read_input_path)


@app.command("reward-map")
def reward_map_cmd(
    dataset: InputArg = None,
    model: Annotated[Optional[str], typer.Option(
        "--model", "--reward", "-m", help="A reward-model file (oprl fit-reward / "
        "learn-reward) of this dataset: the left panel.", show_default=False)] = None,
    task: Annotated[Optional[str], typer.Option(
        "--task", help="The true reward of the right panel: " + builtin_names("task") +
        " or an installed plugin's; 'none' draws no true panel. Default: the dataset's "
        "gt_reward.", show_default=False)] = None,
    policy: Annotated[Optional[list[str]], typer.Option(
        "--policy", "-p", help="A policy file whose rollouts are drawn on both panels "
        "(repeatable; one colour per policy).", show_default=False)] = None,
    episodes: Annotated[int, typer.Option(
        "--episodes", "-n", help="Rollouts per policy: episodes 0..N-1 of `oprl eval --seeds "
        "SEED`, deterministic actions.")] = 1,
    max_steps: Annotated[Optional[int], typer.Option(
        "--max-steps", help="Rollout length (default: the dataset's eval_episode_steps).",
        show_default=False)] = None,
    velocity: Annotated[str, typer.Option(
        "--velocity", help="Which velocities a point is scored with: data (the mean reward over "
        "up to --samples dataset states in that bin, moved to its centre, their velocities "
        "kept; velocity 0 where the data never went) or zero (velocity 0 everywhere).")]
    = "data",
    samples: Annotated[int, typer.Option(
        "--samples", help="Dataset states per bin with --velocity data (a seeded subsample).")]
    = 16,
    bins_per_cell: Annotated[int, typer.Option(
        "--bins-per-cell", help="Heatmap resolution: bins along each side of a maze cell.")]
    = 8,
    size: Annotated[int, typer.Option("--size", help="Width of each panel in pixels.")] = 320,
    seed: SeedOpt = 0,
    output: OutputOpt = None,
    force: ForceOpt = False,
    json_: JsonOpt = False,
) -> None:
    """Draw a maze dataset's (x, y) plane as a PNG: the learned reward model's reward as a
    heatmap (left) beside the true task reward (right), walls dark, the goal a white ring,
    and the rollouts of --policy drawn on both panels (○ start, ● end).

    Each panel is coloured from its own minimum (dark purple) to its own maximum (yellow),
    the numbers under its colour bar: a learned reward is defined only up to scale and
    offset, so compare shapes. Both panels score the same states (see --velocity), so
    velocity-dependent tasks (orbit-ccw, z-shape) show the reward of the data's own motion at
    each point. Prints the PNG's path (--json: also its size, each panel's range and each
    rollout's steps, return and task metrics).
    """
    from oprl_cli import api

    src = read_input_path(dataset, "dataset")
    res = api.reward_map(src, output, model=model, task=task, policies=policy or (),
                         episodes=episodes, max_steps=max_steps, seed=seed, velocity=velocity,
                         samples=samples, bins_per_cell=bins_per_cell, size=size, force=force)
    m = res.map
    for p in m.panels:
        lo, hi = p.range
        log(f"reward-map: {p.title}: min {lo:.4g}, max {hi:.4g}")
    for r in m.rollouts:
        extra = ", ".join(f"{k} {v:.3g}" for k, v in r.items()
                          if k not in ("policy", "episode", "steps", "return", "reward", "start",
                                       "end", "success"))
        log(f"reward-map: {Path(r['policy']).name} episode {r['episode']}: {r['steps']} steps, "
            f"return {r['return']:.4g}" + (f", {extra}" if extra else ""))
    if m.empty_bins:
        log(f"reward-map: {m.empty_bins} of {m.grid.free().sum()} free bins hold no dataset "
            "state: scored at velocity 0")
    log(f"reward-map: {m.image.width}x{m.image.height} -> {res.path}")
    emit(res.path, json_, width=m.image.width, height=m.image.height, velocity=m.velocity,
         states=m.states, empty_bins=m.empty_bins,
         panels=[{"title": p.title, "min": p.range[0], "max": p.range[1]} for p in m.panels],
         rollouts=m.rollouts)
