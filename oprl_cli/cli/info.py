"""`oprl info FILE`."""

from __future__ import annotations

from oprl_cli.cli.app import app
from oprl_cli.cli.common import InputArg, JsonOpt, console, emit_json, read_input_path


@app.command("info")
def info(path: InputArg = None, json_: JsonOpt = False) -> None:
    """Describe a dataset or any oprl file: kind, schema version, provenance (inputs and the
    command that made it), episode and step counts, spaces and reward statistics.

    PATH is a Minari dataset folder or id, a D4RL-style HDF5 file or any oprl file. The table
    goes to stderr; with --json a JSON object goes to stdout, otherwise stdout gets PATH (so
    info can sit in a pipeline).
    """
    from oprl_cli.inspect import describe, render_table

    p = read_input_path(path, "file to describe")
    d = describe(p)
    console.print(render_table(d))
    if json_:
        emit_json(d)
    else:
        print(p, flush=True)
