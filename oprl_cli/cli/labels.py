"""`oprl labels import|export|merge`: label sets of Uni-RLHF, Preference Transformer, LiRE and
npz, and one labels file from several annotators' answers.

Thin glue over :mod:`oprl_cli.formats.foreign_labels`, which documents the layouts, the index
space (``d4rl.qlearning_dataset`` rows) and why their pickles are read through a restricted
unpickler that refuses everything but numeric arrays, lists and numbers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from oprl_cli.cli.app import app
from oprl_cli.cli.examples import epilog
from oprl_cli.cli.common import (ForceOpt, InputArg, JsonOpt, OutputOpt, emit, log,
                                 read_input_path)
from oprl_cli.paths import derive_output
from oprl_cli.errors import OprlError

labels_app = typer.Typer(
    name="labels", no_args_is_help=True, add_completion=False, rich_markup_mode=None,
    help="Import and export preference label sets in other tools' layouts (Uni-RLHF, "
    "Preference Transformer, LiRE, npz); merge several annotators' answers into one labels "
    "file.", epilog=epilog("labels"))
app.add_typer(labels_app, name="labels")

FORMAT_HELP = ("uni-rlhf (crowdsourced human_label), uni-rlhf-fake (scripted fake_label), pt "
               "(Preference Transformer), lire (text), npz (.npz/.npy)")
IndexOpt = Annotated[str, typer.Option(
    "--index", help="What the foreign indices count: qlearning (rows of d4rl.qlearning_dataset, "
    "i.e. the dataset's rows without its timeout rows and last row; what Uni-RLHF and PT use) "
    "or rows (the dataset's own rows).")]


@labels_app.command("import", epilog=epilog("labels import"))
def import_cmd(
    source: Annotated[str, typer.Argument(
        help="The label set: a Uni-RLHF or PT folder (or one file of the set), a LiRE .txt, "
        "an .npz or .npy.", show_default=False)],
    dataset: Annotated[str, typer.Option(
        "--dataset", "-d", help="The dataset the labels were made on (path or Minari id); "
        "the indices are mapped onto its episodes.", show_default=False)],
    output: OutputOpt = None,
    fmt: Annotated[Optional[str], typer.Option(
        "--format", "-f", help=f"Layout of SOURCE: {FORMAT_HELP}. Default: detected from the "
        "names.")] = None,
    segment_length: Annotated[Optional[int], typer.Option(
        "--segment-length", "-L", help="Steps per segment where the layout does not record it "
        "(PT: its --query_len; LiRE; .npy).")] = None,
    index: IndexOpt = "qlearning",
    strict: Annotated[bool, typer.Option(
        "--strict", help="Fail when any segment crosses an episode end, instead of leaving "
        "those pairs out (with a count on stderr).")] = False,
    force: ForceOpt = False,
    json_: JsonOpt = False,
) -> None:
    """Import a foreign label set as an ordinary oprl labels file (for fit-reward).

    Each pair's two segment starts are mapped from the foreign index space onto rows of
    DATASET; a pair whose segment would cross an episode end is left out and counted (or, with
    --strict, refused). Labels keep their meaning: first better -> A, second -> B, equal ->
    equal. Pickles are read with a restricted unpickler: a file that refers to anything but
    numpy arrays (for example a function to call) is refused without running any of it. The
    labels file records the source files (with their SHA-256) in its provenance and the
    layout in every label's teacher. Prints the labels file's path.
    """
    from oprl_cli.formats.common import Provenance
    from oprl_cli.formats.dataset import dataset_sha256, read_dataset
    from oprl_cli.formats.sources import dataset_hash_path
    from oprl_cli.formats.foreign_labels import read_foreign, to_labels
    from oprl_cli.formats.labels import write_labels

    src = Path(source)
    base = src if src.is_file() else src.parent / (src.name or "labels")
    out = derive_output(output, base, "labels", force=force)
    fl = read_foreign(src, fmt, segment_length)
    ds = read_dataset(dataset)
    lab, refused = to_labels(fl, ds, str(dataset), dataset_sha256(dataset), index=index)
    if refused and (strict or refused == len(fl)):
        raise OprlError(f"{fl.files[0]}: {refused} of {len(fl)} pairs have a segment of "
                        f"{fl.length} steps that crosses an episode end of {dataset}; "
                        + ("drop --strict to leave them out" if refused < len(fl) else
                           "pass the dataset these labels were made on (or --index)"))
    if refused:
        log(f"[yellow]note:[/] left out {refused} of {len(fl)} pairs: a segment crosses an "
            "episode end")
    prov = Provenance.make(inputs=[*fl.files, str(dataset_hash_path(dataset))], seed=-1)
    write_labels(lab, out, prov)
    c = lab.counts()
    log(f"labels import: {len(lab)} pairs of {fl.length} steps from {fl.fmt} ({c['A']} first "
        f"better, {c['B']} second, {c['equal']} equal) -> {out}")
    emit(out, json_, format=fl.fmt, pairs=len(lab), refused=refused, length=fl.length,
         files=fl.files)


@labels_app.command("export", epilog=epilog("labels export"))
def export_cmd(
    labels: InputArg = None,
    fmt: Annotated[str, typer.Option(
        "--format", "-f", help=f"Layout to write: {FORMAT_HELP}.", show_default=False)] = "npz",
    output: OutputOpt = None,
    dataset: Annotated[Optional[str], typer.Option(
        "--dataset", "-d", help="The labels' dataset (default: the one recorded in the labels "
        "file).")] = None,
    env: Annotated[Optional[str], typer.Option(
        "--env", help="Uni-RLHF file names: the env name (default: recorded at import, else the "
        "dataset's name).")] = None,
    domain: Annotated[Optional[str], typer.Option(
        "--domain", help="Uni-RLHF file names: the domain (default: recorded at import, else "
        "d4rl).")] = None,
    uuid: Annotated[Optional[str], typer.Option(
        "--uuid", help="Uni-RLHF file names: the uuid (default: recorded at import, else derived "
        "from the labels, so the same labels give the same names).")] = None,
    index: IndexOpt = "qlearning",
    force: ForceOpt = False,
    json_: JsonOpt = False,
) -> None:
    """Export an oprl labels file in a foreign layout.

    Rows are mapped back to the foreign index space. Skipped answers (no preference) and pairs
    whose snippet includes a row that space lacks (a timeout row of d4rl.qlearning_dataset) are
    left out with a count on stderr; all snippets must have one length. uni-rlhf and pt write a
    folder (-o) holding the set's three pickles, lire a text file, npz an .npz. Importing the
    result gives back the same labels. Prints the output path.
    """
    from oprl_cli.formats.foreign_labels import FORMATS, from_labels, write_foreign
    from oprl_cli.formats.labels import read_labels
    from oprl_cli.reward.pool import load_dataset_checked
    from oprl_cli.formats.dataset import dataset_sha256, read_dataset

    if fmt not in FORMATS:
        raise OprlError(f"--format {fmt}: unknown; use one of {', '.join(FORMATS)}")
    path = read_input_path(labels, "labels file")
    lab = read_labels(path)
    if dataset is not None:
        ds = read_dataset(dataset)
        if lab.dataset_sha256 and dataset_sha256(dataset) != lab.dataset_sha256:
            raise OprlError(f"{path}: labels are for another dataset ({lab.dataset}), not "
                            f"{dataset}; pass the dataset the labels were given on")
    else:
        ds, _ = load_dataset_checked(lab.dataset, lab.dataset_sha256, near=path)
    ext = {"lire": ".txt", "npz": ".npz"}.get(fmt, "")
    folder = fmt in ("uni-rlhf", "uni-rlhf-fake", "pt")
    if folder and output is not None:
        out = Path(output)  # a folder may hold several sets: write_foreign checks the files
        if out.exists() and not out.is_dir():
            raise OprlError(f"{out}: is a file; {fmt} writes a folder of three pickles, pass a "
                            "folder as -o")
    else:
        out = derive_output(output, path, fmt.replace("-", "_"), ext, force=force)
    meta = {"env": env, "domain": domain, "uuid": uuid}
    fl, left = from_labels(lab, ds, fmt, index=index, meta=meta)
    if "env" not in fl.meta:
        fl.meta["env"] = str(ds.meta.get("name") or Path(str(lab.dataset)).stem)
    if not len(fl):
        raise OprlError(f"{path}: none of its {len(lab)} pairs can be exported ({left['skipped']}"
                        f" skipped, {left['unmappable']} include a timeout row); try --index rows")
    for k, why in (("skipped", "skipped (no preference)"),
                   ("unmappable", "a snippet includes a timeout row, which "
                    "d4rl.qlearning_dataset drops")):
        if left[k]:
            log(f"[yellow]note:[/] left out {left[k]} of {len(lab)} pairs: {why}")
    files = write_foreign(fl, out, fmt, force=force)
    log(f"labels export: {len(fl)} pairs of {fl.length} steps as {fmt} -> "
        f"{', '.join(str(f) for f in files)}")
    emit(out, json_, format=fmt, pairs=len(fl), files=[str(f) for f in files], **left)


@labels_app.command("merge", epilog=epilog("labels merge"))
def merge_cmd(
    inputs: Annotated[list[str], typer.Argument(
        help="Labels files of one dataset (several annotators, or one file holding several).",
        show_default=False)],
    output: OutputOpt = None,
    rule: Annotated[str, typer.Option(
        "--rule", help="majority: one row per pair, the label most annotators gave (A over B "
        "or B over A; a tie between A and B, or only 'equal' votes, gives equal; an equal vote "
        "counts for neither side); soft: every annotator's answer kept as its own row, so "
        "fit-reward learns the fraction of votes; annotator=NAME: only NAME's answers.")
    ] = "majority",
    min_gold_accuracy: Annotated[Optional[float], typer.Option(
        "--min-gold-accuracy", help="Leave out annotators whose agreement with the gold-check "
        "pairs (the `gold` field) is below this fraction in [0, 1]; an annotator without a "
        "gold answer is kept.", show_default=False)] = None,
    force: ForceOpt = False,
    json_: JsonOpt = False,
) -> None:
    """Merge several annotators' answers into one labels file that fit-reward reads.

    A pair is the unordered question (two snippet starts, length): an answer given with A and
    B the other way round counts for the same pair, flipped. When one annotator answered a
    pair more than once, their last answer counts; skipped answers are no vote. Majority rows
    take the orientation of the pair's first row, the annotator `majority` and a teacher
    `merge:majority A=.. B=.. equal=..`; a pair with only skips is left out. All inputs must
    be labels of one dataset. Prints the merged file's path.
    """
    from oprl_cli.formats.common import Provenance
    from oprl_cli.formats.labels import read_labels, write_labels
    from oprl_cli.reward.agreement import merge_labels, parse_rule

    try:
        parse_rule(rule)
    except ValueError as e:
        raise OprlError(str(e)) from None
    if min_gold_accuracy is not None and not 0.0 <= min_gold_accuracy <= 1.0:
        raise OprlError(f"--min-gold-accuracy must be a fraction in [0, 1], got "
                        f"{min_gold_accuracy}")
    paths = [str(p) for p in inputs]
    labs = [read_labels(p) for p in paths]
    out = derive_output(output, paths[0], "merged", force=force)
    try:
        res = merge_labels(labs, rule, min_gold_accuracy, sources=[str(p) for p in paths])
    except ValueError as e:
        msg = str(e)
        raise OprlError(msg if msg.startswith(tuple(str(p) for p in paths)) else
                        f"{paths[0]}: {msg}") from None
    for name, why in res.left_out.items():
        log(f"[yellow]note:[/] left out {name}: {why}")
    write_labels(res.labels, out, Provenance.make(inputs=paths, seed=-1))
    c = res.labels.counts()
    log(f"labels merge ({rule}): {res.rows_in} answers on {res.pairs} pairs by "
        f"{len(res.kept)} annotator(s) -> {len(res.labels)} rows ({c['A']} A, {c['B']} B, "
        f"{c['equal']} equal) in {out}")
    emit(out, json_, rule=rule, rows=len(res.labels), pairs=res.pairs, answers=res.rows_in,
         annotators=res.kept, left_out=res.left_out)
