"""`oprl pool DATASET`: candidate snippets and pairs to ask about."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from oprl_cli.cli.app import app
from oprl_cli.cli.common import (ForceOpt, InputArg, JsonOpt, OutputOpt, SeedOpt, emit, log,
                                 read_input_path)
from oprl_cli.reward.pool import (DEFAULT_HELDOUT, DEFAULT_LENGTH, DEFAULT_PAIRS,
                                  DEFAULT_SNIPPETS)


@app.command("pool")
def pool_cmd(
    dataset: InputArg = None,
    output: OutputOpt = None,
    length: Annotated[int, typer.Option("--length", "-L", help="Steps per snippet.")]
    = DEFAULT_LENGTH,
    snippets: Annotated[int, typer.Option("--snippets", help="Candidate snippets to draw.")]
    = DEFAULT_SNIPPETS,
    pairs: Annotated[int, typer.Option("--pairs", help="Candidate pairs among the snippets "
                                       "(distinct, unordered).")] = DEFAULT_PAIRS,
    heldout: Annotated[int, typer.Option("--heldout", help="Held-out pairs for measuring "
                                         "accuracy; they use their own snippets, disjoint from "
                                         "the candidates.")] = DEFAULT_HELDOUT,
    heldout_snippets: Annotated[Optional[int], typer.Option(
        "--heldout-snippets", help="Snippets reserved for held-out pairs [default: half of "
        "--snippets].", show_default=False)] = None,
    layout: Annotated[str, typer.Option(
        "--layout", help="episodes: snippets inside episodes from the whole dataset (oprl's); "
        "paper: the paper's candidates, chunks aligned to multiples of --length from the first "
        "10% of rows, with the same held-out pairs as the episodes layout (to measure that "
        "choice, PAPER_DIFFERENCES.md row 7).")] = "episodes",
    seed: SeedOpt = 0,
    force: ForceOpt = False,
    json_: JsonOpt = False,
) -> None:
    """Draw a pool: snippets of --length consecutive steps that never cross an episode end, and
    candidate pairs among them, plus held-out pairs on separate snippets.

    Episodes are cut into non-overlapping chunks from a random offset; --snippets of them become
    candidates and --heldout-snippets are held out, so no held-out pair shares a state with a
    candidate. The pool stores only row indices and refers to the dataset by path and SHA-256.
    Prints the pool's path.
    """
    from oprl_cli import api

    src = read_input_path(dataset, "dataset")
    res = api.pool(src, output, length=length, snippets=snippets, pairs=pairs, heldout=heldout,
                   heldout_snippets=heldout_snippets, seed=seed, layout=layout,
                   force=force)
    pool, out = res.pool, res.path
    for note in res.notes:
        log(f"[yellow]note:[/] {note}")
    n_held = int(pool.heldout_snippet.sum())
    log(f"pool: {pool.num_snippets - n_held} candidate snippets of {length} steps, "
        f"{pool.num_pairs} pairs; {n_held} held-out snippets, {len(pool.heldout)} held-out "
        f"pairs -> {out}")
    emit(out, json_, snippets=pool.num_snippets - n_held, pairs=pool.num_pairs,
         heldout_snippets=n_held, heldout=len(pool.heldout), length=length)
