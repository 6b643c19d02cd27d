"""`oprl collect NAME`: make a D4RL-equivalent dataset locally (glue over oprl_cli.collectors)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from oprl_cli.cli.app import app
from oprl_cli.cli.common import ForceOpt, JsonOpt, SeedOpt, emit, log, progress
from oprl_cli.collectors import COLLECTORS, DEFAULT_NOISE

_NAMES = ", ".join(COLLECTORS)


@app.command("collect")
def collect_cmd(
    name: Annotated[str, typer.Argument(help=f"What to make: {_NAMES}.", show_default=False)],
    steps: Annotated[Optional[int], typer.Option(
        "--steps", help="Number of steps (transitions) in all. Default: 1,000,000 for the "
        "mazes and MuJoCo tasks, 200,000 (1,000 trajectories of 200) for cartpole-free(-wrapped), "
        "which needs a multiple of 200.", show_default=False)] = None,
    seed: SeedOpt = 0,
    noise: Annotated[float, typer.Option(
        "--noise", help="Maze datasets only: standard deviation of Gaussian noise added to the "
        "controller's actions before clipping (Minari's pointmaze v2 data used 0.5).")]
    = DEFAULT_NOISE,
    output: Annotated[Optional[Path], typer.Option(
        "-o", "--output", help="Output path, or a Minari id (NAMESPACE/NAME-vN: the dataset "
        "lands in the local Minari root, $MINARI_DATASETS_PATH or ~/.minari/datasets, where "
        "`minari list local` and minari.load_dataset find it). Default: ./NAME (a Minari "
        "dataset folder), or ./NAME.h5 with --format hdf5; an existing output is never "
        "overwritten without --force.", show_default=False)] = None,
    fmt: Annotated[Optional[str], typer.Option(
        "--format", help="minari (a Minari dataset folder) or hdf5 (oprl's HDF5 file). "
        "Default: hdf5 when the output ends in .h5 or .hdf5, otherwise minari.",
        show_default=False)] = None,
    force: ForceOpt = False,
    json_: JsonOpt = False,
) -> None:
    """Make a D4RL-equivalent dataset locally and print its path.

    maze2d-umaze, maze2d-medium, maze2d-large, maze2d-open: a shortest-path waypoint controller
    drives the PointMaze ball to random target cells in one long run, cut into episodes of the
    evaluation length (300, 600, 800, 150 steps); rewards are the dense ground truth
    exp(-distance) to the fixed evaluation goal; infos keep qpos, qvel and the current target.

    halfcheetah-random, hopper-random: a uniform random policy, episodes of at most 1,000 steps
    (Hopper's end early when it falls), the environment's reward, qpos/qvel in infos.

    cartpole-free: random trajectories of exactly 200 steps of CartPole without termination
    (env oprl/CartPoleFree-v0); rewards: cartpole-balance. The observation's theta is the
    integrated angle (it grows by 2 pi per revolution). cartpole-free-wrapped: the same
    trajectories with theta wrapped to [-pi, pi) (in the data and in its evaluation env), so a
    pole that has swung round looks upright again to a learnt reward; examples/cartpole_table.sh
    uses it for balance.

    The output (default ./NAME, a Minari dataset folder; ./NAME.h5 with --format hdf5) records
    the evaluation environment and the D4RL reference scores. The same --seed gives identical
    data arrays.
    """
    from oprl_cli import api

    total = COLLECTORS[name].default_steps if name in COLLECTORS and steps is None else steps
    with progress() as p:
        task = p.add_task(f"collect {name}", total=total or 0, info="")
        res = api.collect(name, output, steps=steps, seed=seed, noise=noise, format=fmt,
                          force=force,
                          progress=lambda done, n: p.update(task, completed=done, total=n))
    ds = res.dataset
    col = ds.meta.get("collection", {})
    extra = (f", {col['targets_reached']} targets reached" if "targets_reached" in col else "")
    log(f"{name}: {len(ds):,} steps in {ds.num_episodes:,} episodes{extra}; simulated in "
        f"{res.simulate_s:.1f} s, written in {res.write_s:.1f} s")
    emit(res.path, json_, name=name, steps=len(ds), episodes=ds.num_episodes,
         format=res.format, seed=seed)
