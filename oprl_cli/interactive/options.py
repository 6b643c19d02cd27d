"""Options of ``oprl label --interactive`` (declared once here, used by cli/label.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from oprl_cli.reward.acquisition import ACQUISITION_REGISTRY

InteractiveOpt = Annotated[bool, typer.Option(
    "--interactive", "-i", help="A person answers at a prompt on the terminal (keys 1/a = A, "
    "2/b = B, = equal, s skip, u undo, r replay, ? help, q quit); keys are read from the "
    "controlling terminal, so it works in a pipeline. Every answer is saved before the next "
    "pair is shown; re-running resumes (the default -o is <queries>.labels.h5, or "
    "<pool>.live-labels.h5 with --active, so a plain re-run finds it). With --oracle the "
    "simulated teacher answers in the same flow.")]
ActiveOpt = Annotated[Optional[str], typer.Option(
    "--active", help="Live active learning on this pool (with --interactive): after each "
    "answer the model is refitted (--epochs, warm start) and the next pair is the one --acq "
    "picks with every label so far; computed ahead while you watch.", show_default=False)]
ModelOpt = Annotated[Optional[str], typer.Option(
    "--model", help="Reward model to start live active learning from (`oprl fit-reward`). "
    "Without it, an acquisition that needs a model fits one from the labels once they hold a "
    "usable answer and asks random pairs until then (the rule `oprl query` follows).",
    show_default=False)]
AcqOpt = Annotated[str, typer.Option(
    "--acq", help="Acquisition for --active: " + ", ".join(ACQUISITION_REGISTRY.builtin_names())
    + " or an installed plugin's (entry points oprl.acquisitions).")]
NOpt = Annotated[int, typer.Option("-n", "--queries-n", help="Labels to ask for with --active.")]
ViewerOpt = Annotated[Optional[str], typer.Option(
    "--viewer", help="Open each pair's GIF with this command (e.g. 'eog', 'open', 'xdg-open'; "
    "'{}' stands for the path).", show_default=False)]
NoImagesOpt = Annotated[bool, typer.Option(
    "--no-images", help="Never draw images in the terminal; save the GIFs and print paths.")]
ImagesOpt = Annotated[Optional[str], typer.Option(
    "--images", help="Inline image protocol: kitty, iterm, sixel, blocks or none [default: "
    "detected from the terminal; OPRL_IMAGES overrides].", show_default=False)]
GifDirOpt = Annotated[Optional[Path], typer.Option(
    "--gif-dir", help="Keep each pair's GIF and PNG summary in this folder [default: a "
    "temporary folder, removed at the end].", show_default=False)]
SizeOpt = Annotated[int, typer.Option("--size", help="Width of each snippet's panel in pixels.")]
FpsOpt = Annotated[float, typer.Option("--fps", help="Animation speed: dataset steps per "
                                       "second.")]
ThinkOpt = Annotated[float, typer.Option(
    "--think-s", help="With --oracle: seconds the simulated teacher watches each pair before "
    "answering (a person's time; the latency benchmark uses 3).")]
EpochsOpt = Annotated[int, typer.Option("--epochs", help="Refit epochs per answer with --active "
                                        "(the paper: 1).")]
NoSpeculateOpt = Annotated[bool, typer.Option(
    "--no-speculate", help="With --active: do not compute the next query ahead (slower; for "
    "comparison).")]
LatencyLogOpt = Annotated[Optional[str], typer.Option(
    "--latency-log", help="Write answer -> next-pair latencies (JSON) to this file.",
    show_default=False, hidden=True)]

# ---- the browser page (`--serve`, oprl_cli/web) and simulated remote annotators -------------------
ServeOpt = Annotated[bool, typer.Option(
    "--serve", help="Serve a labelling page in the browser (needs `oprl[web]`): the two snippets "
    "play side by side in step (pause, scrub, 0.25-2x), with the static summary, keys and "
    "buttons, undo and progress. Prints 'url: http://HOST:PORT/' on stderr and, when every pair "
    "is answered or on Ctrl-C, the labels path on stdout. Several annotators may label at once "
    "(--annotators, --per-pair); with --active the model is refitted on everyone's answers "
    "(one named annotator: exactly the terminal's live sequence). Works in a Jupyter IFrame "
    "(see examples/label_in_browser.md).")]
HostOpt = Annotated[str, typer.Option(
    "--host", help="Address to listen on with --serve. Off loopback every request needs its "
    "token (403 otherwise).")]
PortOpt = Annotated[int, typer.Option("--port", help="Port for --serve; 0 = any free one.")]
AnnotatorsOpt = Annotated[Optional[str], typer.Option(
    "--annotators", help="With --serve: comma-separated names (alice,bob); each gets a link with "
    "their own secret token, and the token is required on every request. Without it, each "
    "person opens the url with ?annotator=NAME (loopback only).", show_default=False)]
PerPairOpt = Annotated[int, typer.Option(
    "--per-pair", help="With --serve: ask each pair of this many different annotators (K); a "
    "pair is never shown to two annotators at once unless K > 1.")]
GoldOpt = Annotated[Optional[str], typer.Option(
    "--gold", help="With --serve: a labels file of known answers; its pairs are mixed in at "
    "--gold-rate and each answer to one records the gold answer (field `gold`).",
    show_default=False)]
GoldRateOpt = Annotated[float, typer.Option(
    "--gold-rate", help="With --gold: the chance that an annotator's next pair is a gold pair.")]
InstructionsOpt = Annotated[Optional[str], typer.Option(
    "--instructions", help="With --serve: a Markdown file shown on the page above the pair "
    "(raw HTML is escaped).", show_default=False)]
RemoteOpt = Annotated[Optional[str], typer.Option(
    "--remote", help="With --oracle: answer as a simulated annotator through the page's HTTP "
    "API at this url (the one `--serve` printed), thinking --think-s per pair.",
    show_default=False)]
AnnotatorOpt = Annotated[Optional[str], typer.Option(
    "--annotator", help="With --remote: the annotator's name (not needed when the url carries "
    "a token).", show_default=False)]
MaxAnswersOpt = Annotated[Optional[int], typer.Option(
    "--max-answers", help="With --remote: stop after this many answers.", show_default=False)]
