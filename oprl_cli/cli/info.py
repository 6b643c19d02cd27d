"""`oprl info FILE`."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from oprl_cli.cli.app import app
from oprl_cli.cli.common import (InputArg, JsonOpt, builtin_names, console, emit_json,
                                 read_input_path)


@app.command("info")
def info(path: InputArg = None, json_: JsonOpt = False,
         task: Annotated[Optional[str], typer.Option(
             "--task", help="For a dataset: also the return and behaviour metric of this task "
             "reward per episode (mean ± SE, min, max over the dataset's episodes), counted as "
             "`oprl eval --task` counts a policy's: " + builtin_names("task") + " or an "
             "installed plugin's.", show_default=False)] = None) -> None:
    """Describe a dataset or any oprl file: kind, schema version, provenance (inputs and the
    command that made it) and what it holds: a dataset's episode and step counts, spaces and
    reward statistics; labels' answers by kind (A, B, equal, skipped), teachers, dataset and
    pool; a reward model's kind, members, architecture, what it was trained on (labels,
    epochs), train loss and accuracy and held-out accuracy; queries' acquisition and score
    range; a pool's snippets and pairs; a policy's algorithm, its full config, training length
    and the reward it was trained on; an eval report's score table.

    PATH is a Minari dataset folder or id, a D4RL-style HDF5 file or any oprl file. The table
    goes to stderr; with --json a JSON object goes to stdout, otherwise stdout gets PATH (so
    info can sit in a pipeline).
    """
    from oprl_cli.inspect import describe, render_table

    p = read_input_path(path, "file to describe")
    d = describe(p, task)
    console.print(render_table(d))
    if json_:
        emit_json(d)
    else:
        print(p, flush=True)
