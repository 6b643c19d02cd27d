"""`oprl label QUERIES --oracle`: answer queries and append the answers to a labels file."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Optional

import typer

from oprl_cli.cli.app import app
from oprl_cli.cli.common import builtin_names
from oprl_cli.cli.common import (ForceOpt, InputArg, JsonOpt, SeedOpt, emit, log,
                                 read_input_path)
from oprl_cli.paths import derive_output
from oprl_cli.cli.common import DeviceOpt, PrecisionOpt
from oprl_cli.device import use_device
from oprl_cli.reward.model import use_precision
from oprl_cli.interactive import options as ia

# ---- teacher options (shared with learn-reward) ------------------------------------------------
TaskOpt = Annotated[str, typer.Option(
    "--task", help="Reward the simulated teacher judges by: 'gt' (the dataset's own rewards) or "
    "a task reward: " + builtin_names("task") + ", or an installed plugin's (entry points "
    "oprl.tasks).")]
BetaOpt = Annotated[float, typer.Option(
    "--beta", help="Teacher's Boltzmann rationality: P(A) = sigmoid(beta (R_A - R_B)); inf = "
    "perfectly rational.")]
GammaOpt = Annotated[float, typer.Option(
    "--gamma", help="Teacher's myopic discount: step t of L weighs gamma^(L-1-t).")]
MistakeOpt = Annotated[float, typer.Option(
    "--mistake", help="Probability that the teacher flips an A/B answer.")]
SkipOpt = Annotated[Optional[float], typer.Option(
    "--skip-below", help="Skip a pair when both snippet returns are below this.",
    show_default=False)]
EqualOpt = Annotated[Optional[float], typer.Option(
    "--equal-within", help="Answer 'equal' when the two returns differ by less than this.",
    show_default=False)]


def teacher_config(task: str, beta: float, gamma: float, mistake: float,
                   skip_below: float | None, equal_within: float | None):
    from oprl_cli.api import teacher

    return teacher(task, beta, gamma, mistake, skip_below, equal_within)


@app.command("label")
def label_cmd(
    queries: InputArg = None,
    oracle: Annotated[bool, typer.Option(
        "--oracle", help="Answer with a simulated teacher (B-Pref's knobs below).")] = False,
    output: Annotated[Optional[Path], typer.Option(
        "-o", "--output", help="Labels file; an existing one is appended to (pairs it already "
        "holds are not asked again). Default: beside the queries.", show_default=False)] = None,
    task: TaskOpt = "gt",
    beta: BetaOpt = math.inf,
    gamma: GammaOpt = 1.0,
    mistake: MistakeOpt = 0.0,
    skip_below: SkipOpt = None,
    equal_within: EqualOpt = None,
    seed: SeedOpt = 0,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing -o instead of "
                                        "appending to it.")] = False,
    json_: JsonOpt = False,
    # --interactive (human labelling; oprl_cli/interactive)
    interactive: ia.InteractiveOpt = False,
    active: ia.ActiveOpt = None,
    model: ia.ModelOpt = None,
    acq: ia.AcqOpt = "ensem-dis",
    n: ia.NOpt = 20,
    viewer: ia.ViewerOpt = None,
    no_images: ia.NoImagesOpt = False,
    images: ia.ImagesOpt = None,
    gif_dir: ia.GifDirOpt = None,
    size: ia.SizeOpt = 240,
    fps: ia.FpsOpt = 12.0,
    think_s: ia.ThinkOpt = 0.0,
    epochs: ia.EpochsOpt = 1,
    no_speculate: ia.NoSpeculateOpt = False,
    latency_log: ia.LatencyLogOpt = None,
    serve: ia.ServeOpt = False,
    host: ia.HostOpt = "127.0.0.1",
    port: ia.PortOpt = 0,
    annotators: ia.AnnotatorsOpt = None,
    per_pair: ia.PerPairOpt = 1,
    gold: ia.GoldOpt = None,
    gold_rate: ia.GoldRateOpt = 0.0,
    instructions: ia.InstructionsOpt = None,
    remote: ia.RemoteOpt = None,
    annotator: ia.AnnotatorOpt = None,
    max_answers: ia.MaxAnswersOpt = None,
    device: DeviceOpt = "auto",
    precision: PrecisionOpt = "auto",
) -> None:
    """Answer the queries (A better, B better, equal, or skip) and append the answers, with
    the teacher and the time of each, to a labels file.

    With --oracle a simulated teacher answers from the dataset's rewards (or --task): exactly
    when --beta is inf, and with B-Pref's imperfections (--beta, --gamma, --mistake,
    --skip-below, --equal-within) otherwise. With --interactive a person answers at a
    terminal prompt (or --active: live active learning, refitting after each answer); the
    simulated teacher can answer in that same flow (--interactive --oracle). With --serve
    people answer in a browser page, one or many at once; --oracle --remote URL is a
    simulated annotator of such a page. Prints the labels file's path.
    """
    if active:
        use_device(device)
        use_precision(precision)
    from oprl_cli.errors import OprlError
    from oprl_cli.formats.labels import LABEL_NAMES

    serve_only = [n for n, v in (("--annotators", annotators), ("--per-pair", per_pair != 1),
                                 ("--gold", gold), ("--gold-rate", gold_rate != 0.0),
                                 ("--instructions", instructions),
                                 ("--host", host != "127.0.0.1"), ("--port", port != 0)) if v]
    if serve_only and not serve:
        raise OprlError(f"{', '.join(serve_only)} {'is' if len(serve_only) == 1 else 'are'} for "
                        "the browser page: add --serve")
    remote_only = [n for n, v in (("--annotator", annotator),
                                  ("--max-answers", max_answers is not None)) if v]
    if remote_only and not remote:
        raise OprlError(f"{', '.join(remote_only)} {'is' if len(remote_only) == 1 else 'are'} "
                        "for a simulated annotator of a page: add --oracle --remote URL")
    if serve and (interactive or oracle or remote):
        raise OprlError("--serve is for people in a browser; use it without --interactive/"
                        "--oracle (simulated annotators join with --oracle --remote URL)")
    if serve:
        from oprl_cli.web.cli import label_serve

        return label_serve(queries=queries, output=output, active=active, model=model, acq=acq,
                           n=n, epochs=epochs, seed=seed, size=size, fps=fps, host=host,
                           port=port, annotators=annotators, per_pair=per_pair, gold=gold,
                           gold_rate=gold_rate, instructions=instructions, force=force,
                           as_json=json_)
    if remote:
        if not oracle:
            raise OprlError("--remote answers as a simulated annotator: add --oracle")
        from oprl_cli.web.cli import label_remote

        return label_remote(remote, annotator,
                            teacher_config(task, beta, gamma, mistake, skip_below, equal_within),
                            seed=seed, think_s=think_s, max_answers=max_answers,
                            latency_log=latency_log, as_json=json_)

    if interactive:
        from oprl_cli.interactive import label_interactive

        teacher = teacher_config(task, beta, gamma, mistake, skip_below, equal_within) \
            if oracle else None
        return label_interactive(
            queries=queries, output=output, active=active, model=model, acq=acq, n=n,
            viewer=viewer, no_images=no_images, images=images, gif_dir=gif_dir, size=size,
            fps=fps, think_s=think_s, epochs=epochs, speculate=not no_speculate,
            teacher=teacher, seed=seed, force=force, as_json=json_, latency_log=latency_log)
    if not oracle:
        raise OprlError("say who answers: --oracle (a simulated teacher) or --interactive "
                        "(a person at the terminal)")
    from oprl_cli import api

    src = read_input_path(queries, "queries")
    res = api.label(src, output, teacher_config=teacher_config(task, beta, gamma, mistake,
                                                               skip_below, equal_within),
                    seed=seed, force=force)
    new, out = res.labels, res.path
    if res.already:
        log(f"{res.already} of {res.already + len(new)} queries are already in {out}; not "
            "asked again")
    counts = {LABEL_NAMES[v]: int((new.label == v).sum()) for v in LABEL_NAMES}
    log(f"{res.teacher.describe()}: {len(new)} answers ("
        + ", ".join(f"{k} {v}" for k, v in counts.items() if v) + f"); {res.total} labels in "
        f"{out}")
    emit(out, json_, added=len(new), labels=res.total, counts=counts)


def _subset(q, mask):
    import dataclasses

    return dataclasses.replace(q, **{k: getattr(q, k)[mask] for k in
                                     ("pair_index", "start_a", "start_b", "length", "score")})
