"""`oprl query POOL --acq ACQ -n K`: choose the next snippet pairs to ask about."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from oprl_cli.cli.app import app
from oprl_cli.cli.common import builtin_names
from oprl_cli.cli.common import (ForceOpt, InputArg, JsonOpt, OutputOpt, SeedOpt, console, emit,
                                 log, read_input_path)
from oprl_cli.cli.common import DeviceOpt, McMasksOpt, PrecisionOpt, preset_opt
from oprl_cli.device import use_device
from oprl_cli.reward.model import use_precision

AcqOpt = Annotated[str, typer.Option(
    "--acq", help="Acquisition function: " + builtin_names("acquisition") + " (ensem-* score "
    "with an ensemble, drop-* with MC dropout; *-dis = disagreement p(1-p) of the posterior "
    "samples' votes, *-info = information gain H(mean p) - mean H(p)), or an installed "
    "plugin's (entry points oprl.acquisitions).")]
TieBreakOpt = Annotated[Optional[str], typer.Option(
    "--tie-break", help="How pairs with equal scores are ordered (the paper's hard-vote "
    "disagreement takes only 4 values with 7 members, so many pairs tie): soft (by the soft "
    "disagreement, the std of the samples' Bradley-Terry probabilities, then at random), "
    "random (seeded), first (the lowest pair index, the paper's argmax; --preset paper) "
    "[default: random, which beat soft on 9-seed maze runs: results/acquisition.md].",
    show_default=False)]


def _show(queries, n_show: int = 10) -> None:
    from rich.table import Table

    t = Table(title=f"{len(queries)} queries ({queries.acquisition})", title_justify="left")
    for c in ("#", "pair", "A start", "B start", "steps", "score"):
        t.add_column(c, justify="right")
    for k in range(min(n_show, len(queries))):
        t.add_row(str(k), str(queries.pair_index[k]), str(queries.start_a[k]),
                  str(queries.start_b[k]), str(queries.length[k]), f"{queries.score[k]:.4g}")
    if len(queries) > n_show:
        t.add_row("...", "", "", "", "", "")
    console.print(t)


@app.command("query")
def query_cmd(
    pool: InputArg = None,
    acq: AcqOpt = "ensem-dis",
    n: Annotated[int, typer.Option("-n", "--num", help="Number of queries to choose.")] = 1,
    model: Annotated[Optional[Path], typer.Option(
        "--model", help="Reward model scoring the pairs (from fit-reward or learn-reward). "
        "Without it, one is fitted from --labels; with neither (or no usable labels), the round "
        "is random: the rule of oprl_cli.reward.loop.scorer_for.",
        show_default=False)] = None,
    labels: Annotated[Optional[Path], typer.Option(
        "--labels", help="Labels given so far: their pairs are never asked again, and without "
        "--model they train the scoring model.", show_default=False)] = None,
    acq_beta: Annotated[Optional[float], typer.Option(
        "--acq-beta", help="Bradley-Terry temperature of information gain [default: the "
        "model's beta, 1, the temperature it is trained with; the paper's code used 10: "
        "PAPER_DIFFERENCES.md compares the two].", show_default=False)] = None,
    normalize_inputs: Annotated[Optional[bool], typer.Option(
        "--normalize-inputs/--raw-inputs", help="For the model fitted from --labels (no "
        "--model): standardise its inputs with the dataset's per-feature mean and std "
        "(fit-reward's default) or feed them raw as the paper's code does.",
        show_default=False)] = None,
    budget_s: Annotated[Optional[float], typer.Option(
        "--budget-s", help="Anytime search: stop scoring after about this many seconds and "
        "return the best pairs found so far.", show_default=False)] = None,
    mc_masks: McMasksOpt = "fixed",
    tie_break: TieBreakOpt = None,
    output: OutputOpt = None,
    seed: SeedOpt = 0,
    force: ForceOpt = False,
    json_: JsonOpt = False,
    device: DeviceOpt = "auto",
    precision: PrecisionOpt = "auto",
    preset: preset_opt("query") = None,
) -> None:
    """Choose the N most informative candidate pairs of a pool and write them as queries.

    POOL is a pool (oprl pool) or a dataset; for a dataset, its default pool is made (or
    reused) beside it and recorded in the queries. Each posterior sample's reward is computed
    once per pool state, snippet returns come from prefix sums, and all pairs are scored as
    array operations. Pairs in --labels are never asked again, and one batch never asks two
    pairs sharing a snippet. Prints the queries' path.
    """
    use_device(device)
    use_precision(precision)
    from oprl_cli import api

    src = read_input_path(pool, "pool or dataset")
    cfg = None if normalize_inputs is None else api.reward_config(normalize=normalize_inputs)
    res = api.choose_queries(src, acq, n, model=model, labels=labels, output=output, seed=seed,
                             budget_s=budget_s, beta=acq_beta, mc_masks=mc_masks, force=force,
                             reward_config=cfg, tie_break=tie_break)
    for note in res.notes:
        log(note)
    if res.scorer.note:
        log(res.scorer.note)
    for note in res.search.notes:
        log(f"[yellow]note:[/] {note}")
    q, out = res.queries, res.path
    _show(q)
    log(f"scored {res.search.scored} of {res.search.candidates} unlabelled pairs in "
        f"{res.search.seconds:.2f} s -> {out}")
    if res.search.top_ties is not None:
        log(f"{res.search.top_ties} pairs share the top score {res.search.top_score:.4g}; "
            f"after --tie-break {res.search.tie_break}: {res.search.top_ties_after}")
    emit(out, json_, queries=len(q), acquisition=q.acquisition, pool=str(res.pool_path),
         scored=res.search.scored, candidates=res.search.candidates)
