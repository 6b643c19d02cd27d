"""`oprl export DATASET --format d4rl`: a dataset as a flat D4RL-style HDF5 file."""

from __future__ import annotations

from typing import Annotated

import typer

from oprl_cli.cli.app import app
from oprl_cli.cli.common import emit, ForceOpt, InputArg, JsonOpt, log, OutputOpt, read_input_path
from oprl_cli.paths import derive_output
from oprl_cli.errors import OprlError


@app.command("export")
def export_cmd(
    dataset: InputArg = None,
    fmt: Annotated[str, typer.Option(
        "--format", "-f", help="Layout to write: d4rl (flat HDF5 as D4RL's get_dataset reads "
        "it).")] = "d4rl",
    next_observations: Annotated[bool, typer.Option(
        "--next-observations/--no-next-observations", help="Also write next_observations "
        "(D4RL's raw files lack them; qlearning_dataset derives them).")] = True,
    output: OutputOpt = None,
    force: ForceOpt = False,
    json_: JsonOpt = False,
) -> None:
    """Export a dataset (Minari folder or id, oprl or D4RL HDF5) for code written for D4RL.

    Writes observations, actions, rewards, terminals, timeouts (an episode's last row has one
    of the two set), next_observations, infos/* and metadata/* (ref_min_score, ref_max_score
    and oprl's metadata as JSON in metadata/oprl_meta); the root carries oprl's provenance
    attributes. The data is streamed in chunks of rows, so datasets larger than memory export
    in bounded memory. Prints the output path.
    """
    from oprl_cli.formats.common import Provenance
    from oprl_cli.formats.d4rl import dataset_meta, iter_chunks, write_d4rl
    from oprl_cli.formats.sources import dataset_hash_path

    if fmt != "d4rl":
        raise OprlError(f"--format {fmt}: unknown; oprl exports d4rl (write Minari or oprl "
                        "HDF5 with any command's -o)")
    src = read_input_path(dataset, "dataset")
    out = derive_output(output, src, "d4rl", ".hdf5", force=force)
    meta = dataset_meta(src)
    prov = Provenance.make(inputs=[str(dataset_hash_path(src))])
    info = write_d4rl(iter_chunks(src), out, meta, prov, next_observations=next_observations)
    log(f"export: {info['steps']} steps, {info['episodes']} episodes as d4rl -> {out}")
    emit(out, json_, format=fmt, **info)
