"""`oprl query POOL --acq ACQ -n K`: choose the next snippet pairs to ask about."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from oprl_cli.cli.app import app
from oprl_cli.cli.common import builtin_names
from oprl_cli.cli.common import (ForceOpt, InputArg, JsonOpt, OutputOpt, SeedOpt, console,
                                 derive_output, emit, log, read_input_path)

AcqOpt = Annotated[str, typer.Option(
    "--acq", help="Acquisition function: " + builtin_names("acquisition") + " (ensem-* score "
    "with an ensemble, drop-* with MC dropout; *-dis = disagreement p(1-p) of the posterior "
    "samples' votes, *-info = information gain H(mean p) - mean H(p)), or an installed "
    "plugin's (entry points oprl.acquisitions).")]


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
        "model's beta, 1, the temperature it is trained with; the paper's code used 10, which "
        "did worse on maze2d-umaze].", show_default=False)] = None,
    budget_s: Annotated[Optional[float], typer.Option(
        "--budget-s", help="Anytime search: stop scoring after about this many seconds and "
        "return the best pairs found so far.", show_default=False)] = None,
    output: OutputOpt = None,
    seed: SeedOpt = 0,
    force: ForceOpt = False,
    json_: JsonOpt = False,
) -> None:
    """Choose the N most informative candidate pairs of a pool and write them as queries.

    POOL is a pool (oprl pool) or a dataset; for a dataset, its default pool is made (or
    reused) beside it and recorded in the queries. Each posterior sample's reward is computed
    once per pool state, snippet returns come from prefix sums, and all pairs are scored as
    array operations. Pairs in --labels are never asked again, and one batch never asks two
    pairs sharing a snippet. Prints the queries' path.
    """
    from oprl_cli.errors import OprlError
    from oprl_cli.formats.common import Provenance
    from oprl_cli.formats.labels import read_labels
    from oprl_cli.formats.queries import write_queries
    from oprl_cli.reward.loop import queries_from_search, scorer_for
    from oprl_cli.reward.pool import check_labels_for_pool, labelled_pairs, open_pool_input
    from oprl_cli.reward.select import parse_acquisition, search

    kind, _ = parse_acquisition(acq)
    if n < 1:
        raise OprlError(f"-n must be at least 1, got {n}")
    if budget_s is not None and budget_s <= 0:
        raise OprlError(f"--budget-s must be positive, got {budget_s}")
    src = read_input_path(pool, "pool or dataset")
    out = derive_output(output, src, "queries", force=force)
    the_pool, pool_path, ds, _, made = open_pool_input(src)
    if made:
        log(f"made the default pool {pool_path} ({the_pool.num_pairs} candidate pairs)")
    elif str(pool_path) != src:
        log(f"using the default pool {pool_path}")

    lab = None
    if labels is not None:
        lab = read_labels(labels)
        check_labels_for_pool(the_pool, lab, str(labels))
    exclude = labelled_pairs(the_pool, lab)

    if kind is not None and model is None and lab is not None and len(lab) == 0:
        from oprl_cli.errors import FormatError

        raise FormatError(labels, "holds no labels",
                          "label some pairs first, or omit --labels for a random round")
    inputs = [pool_path]
    scorer_model = None
    if kind is not None and model is not None:
        from oprl_cli.reward.model import load_reward_model

        scorer_model = load_reward_model(model)
        inputs.append(model)
    sc = scorer_for(acq, ds, model=scorer_model, model_ref=None if model is None else str(model),
                    labels=lab, labels_ref=None if labels is None else str(labels), seed=seed)
    if sc.note:
        log(sc.note)
    used, scorer, model_desc = sc.used, sc.model, sc.description
    if lab is not None:
        inputs.append(labels)

    res = search(scorer, ds, the_pool, used, n, exclude, seed, budget_s, acq_beta)
    for note in res.notes:
        log(f"[yellow]note:[/] {note}")
    q = queries_from_search(res, the_pool, pool_path, model_desc, acq,
                            None if labels is None else str(labels))
    write_queries(q, out, Provenance.make(inputs, seed=seed))
    _show(q)
    log(f"scored {res.scored} of {res.candidates} unlabelled pairs in {res.seconds:.2f} s "
        f"-> {out}")
    emit(out, json_, queries=len(q), acquisition=q.acquisition, pool=str(pool_path),
         scored=res.scored, candidates=res.candidates)
