"""`oprl collect NAME`: make a D4RL-equivalent dataset locally (glue over oprl_cli.collect)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from oprl_cli.cli.app import app
from oprl_cli.cli.common import ForceOpt, JsonOpt, SeedOpt, emit, log, progress
from oprl_cli.collect import COLLECTORS, DEFAULT_NOISE
from oprl_cli.errors import OprlError

_NAMES = ", ".join(COLLECTORS)


@app.command("collect")
def collect_cmd(
    name: Annotated[str, typer.Argument(help=f"What to make: {_NAMES}.", show_default=False)],
    steps: Annotated[Optional[int], typer.Option(
        "--steps", help="Number of steps (transitions) in all. Default: 1,000,000 for the "
        "mazes and MuJoCo tasks, 200,000 (1,000 trajectories of 200) for cartpole-free, "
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
    (env oprl/CartPoleFree-v0); rewards: cartpole-balance.

    The output (default ./NAME, a Minari dataset folder; ./NAME.h5 with --format hdf5) records
    the evaluation environment and the D4RL reference scores. The same --seed gives identical
    data arrays.
    """
    from oprl_cli.collect import collect
    from oprl_cli.formats.common import Provenance
    from oprl_cli.formats.dataset import minari_id_output, output_format, write_dataset

    if name not in COLLECTORS:
        raise OprlError(f"unknown dataset name '{name}'; choose one of: {_NAMES}")
    if fmt is not None and fmt not in ("minari", "hdf5"):
        raise OprlError(f"--format must be minari or hdf5, got '{fmt}'")
    if output is None:
        output = Path(name + (".h5" if fmt == "hdf5" else ""))
    elif minari_id_output(output) is not None:  # -o NAMESPACE/NAME-vN: into the Minari root
        if fmt == "hdf5":
            raise OprlError(f"-o {output} names a Minari dataset; drop --format hdf5 or give a "
                            "path ending in .h5")
        output = minari_id_output(output)
    out_fmt = output_format(output, fmt)
    if output.exists() and not force:
        raise OprlError(f"{output}: already exists; pass --force to overwrite it or choose "
                        "another -o")
    total = COLLECTORS[name].default_steps if steps is None else steps
    t0 = time.perf_counter()
    with progress() as p:
        task = p.add_task(f"collect {name}", total=total, info="")
        ds = collect(name, steps=steps, seed=seed, noise=noise,
                     progress=lambda done, n: p.update(task, completed=done, total=n))
        t_sim = time.perf_counter() - t0
        p.update(task, info=f"writing {out_fmt}")
        write_dataset(ds, output, Provenance.make(inputs=[], seed=seed), fmt=out_fmt)
    t_all = time.perf_counter() - t0
    col = ds.meta.get("collection", {})
    extra = (f", {col['targets_reached']} targets reached" if "targets_reached" in col else "")
    log(f"{name}: {len(ds):,} steps in {ds.num_episodes:,} episodes{extra}; simulated in "
        f"{t_sim:.1f} s, written in {t_all - t_sim:.1f} s")
    emit(output, json_, name=name, steps=len(ds), episodes=ds.num_episodes, format=out_fmt,
         seed=seed)
