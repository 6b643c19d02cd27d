"""`oprl table`: the paper's tables (markdown, JSON, CSV) and learning curves (PNG) from result
files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from oprl_cli.cli.app import app
from oprl_cli.cli.common import ForceOpt, JsonOpt, console, emit, log


def stdin_paths() -> list[str]:
    """Every non-empty line of stdin as a path (a --json line: its "output")."""
    import json
    import sys

    from oprl_cli.errors import OprlError

    if sys.stdin is None or sys.stdin.isatty():
        raise OprlError("no inputs: pass degradation JSON results, learn-reward summary.json "
                        "files, eval reports or folders holding them, or pipe their paths in")
    out = []
    for line in sys.stdin.read().splitlines():
        line = line.strip()
        if line.startswith("{"):
            try:
                line = str(json.loads(line).get("output") or line)
            except ValueError:
                pass
        if line:
            out.append(line)
    if not out:
        raise OprlError("no input paths arrived on stdin: did the previous pipeline step fail?")
    return out


@app.command("table")
def table_cmd(
    inputs: Annotated[Optional[list[str]], typer.Argument(
        help="Result files or folders (searched recursively): `oprl degradation` JSON "
        "results, learn-reward summary.json files, eval reports; omitted or '-' reads paths "
        "from stdin, one a line (e.g. what earlier commands printed).", show_default=False)]
    = None,
    output: Annotated[Path, typer.Option(
        "-o", "--output", help="Folder for tables.md (every table), degradation / oprl / "
        "accuracy .md .json .csv and the PNG learning curves.")] = Path("tables"),
    plots: Annotated[bool, typer.Option("--plots/--no-plots", help="Draw the learning curves "
                                        "(held-out accuracy vs labels; normalised return vs "
                                        "labels where earlier rounds' models were "
                                        "evaluated).")] = True,
    stats: Annotated[Optional[bool], typer.Option(
        "--stats/--no-stats", help="IQM with stratified-bootstrap 95 % intervals and each "
        "acquisition's probability of improvement over Random with paired per-seed "
        "differences (rliable: pip install 'oprl[stats]') [default: when rliable is "
        "installed].", show_default=False)] = None,
    reps: Annotated[int, typer.Option("--reps", help="Bootstrap resamples per interval.")]
    = 2000,
    force: ForceOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Aggregate results into the paper's tables: the reward-degradation table (GT / Avg /
    Zero / Random mean ± SE, degradation %) per dataset and algorithm; the OPRL table (mean ±
    SE over seeds of the score 100 (R - R_random) / (R_GT - R_random) that `oprl eval
    --random-return --gt-return` computed, per dataset and acquisition); the held-out accuracy
    after each round. An eval report is matched to its learn-reward run by the SHA-256 of the
    reward model its policy's data was relabelled with. With rliable, every table also gets
    each acquisition's IQM with its stratified-bootstrap 95 % interval, its probability of
    improvement over Random (and its interval) and the paired per-seed differences, and the
    curves show IQM with bootstrap bands. Prints the path of tables.md."""
    from oprl_cli import api

    paths = [p for p in (inputs or []) if p != "-"]
    if not inputs or "-" in inputs:
        paths += stdin_paths()
    if reps < 100:
        from oprl_cli.errors import OprlError

        raise OprlError(f"--reps must be at least 100, got {reps}")
    res = api.tables(paths, output, plots=plots, force=force,
                     warn=lambda s: log(f"[yellow]note:[/] {s}"), stats=stats, reps=reps)
    console.print(res.markdown, markup=False, highlight=False)
    log(f"wrote {len(res.files)} files into {output}")
    emit(res.path, as_json, files=[str(f) for f in res.files],
         degradation_rows=len(res.degradation), oprl_rows=len(res.oprl["rows"]),
         accuracy_rows=len(res.accuracy))
