"""Options and conventions shared by every command, defined once.

Pipeline convention: each command prints the path of what it wrote on stdout (or a JSON object
with ``--json``); when its input argument is omitted or ``-`` it reads the input path from
stdin. Everything for people (progress, tables, logs) goes to stderr.
"""

from __future__ import annotations

import json
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Iterator, Optional

import typer
from rich.console import Console
from typer.core import TyperCommand
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, ProgressColumn,
                           TextColumn, TimeElapsedColumn, TimeRemainingColumn)
from rich.text import Text

from oprl_cli.errors import OprlError
from oprl_cli.formats.common import strict_dumps
from oprl_cli.envs.task_rewards import TASK_REGISTRY
from oprl_cli.reward.acquisition import ACQUISITION_REGISTRY
from oprl_cli.rl import ALGORITHM_REGISTRY, get_algorithm


@dataclass
class _State:
    verbose: bool = False


STATE = _State()

#: rich console on stderr: the only place human-facing output goes.
console = Console(stderr=True, highlight=False)

# ---- shared options (use these in every command) ---------------------------------------------
SeedOpt = Annotated[int, typer.Option("--seed", help="Seed of every random choice; the same seed "
                                      "gives the same output.")]
OutputOpt = Annotated[Optional[Path], typer.Option(
    "-o", "--output", help="Output path. Default: beside the input, named after the input and "
    "the command; an existing file is never overwritten without --force.")]
DatasetOutputOpt = Annotated[Optional[Path], typer.Option(
    "-o", "--output", help="Output path, or a Minari id (NAMESPACE/NAME-vN: a Minari dataset in "
    "the local root, $MINARI_DATASETS_PATH or ~/.minari/datasets, where `minari list local` and "
    "minari.load_dataset find it). Default: beside the input, named after the input and the "
    "command (in the current folder for an input given by Minari id); an existing output is "
    "never overwritten without --force.")]
ForceOpt = Annotated[bool, typer.Option("--force", help="Overwrite an existing output.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print a JSON object on stdout instead of "
                                       "the output path.")]
DeviceOpt = Annotated[str, typer.Option(
    "--device", help="Where torch computes: auto (a CUDA GPU when torch sees one, else the CPU), "
    "cpu, cuda or cuda:N. Files written do not depend on it.")]
PrecisionOpt = Annotated[str, typer.Option(
    "--precision", help="Arithmetic of the reward network when it scores or relabels (training "
    "is always float32): float32; bfloat16 (hidden layers in bfloat16, sums in float32; its "
    "agreement with float32 is measured by benchmarks/bench_reward_forward.py --agreement); auto "
    "(bfloat16 where the hardware multiplies it natively -- AMX or AVX512-BF16 CPUs, CUDA GPUs "
    "-- else float32).")]
McMasksOpt = Annotated[str, typer.Option(
    "--mc-masks", help="MC dropout (drop-*): the posterior samples when scoring pairs: fixed "
    "(sample s is the network under mask s for every pair, so each sample is one reward "
    "function) or per-pair (the paper's code: every pair draws its own masks).")]


def _apply_preset(ctx: typer.Context, value: Optional[str]) -> Optional[str]:
    """``--preset NAME`` (eager: parsed before the other options): the preset's values for this
    command become the defaults of its options, so an option given on the command line still
    wins (click's ``default_map``)."""
    if value:
        from oprl_cli import presets

        vals = presets.option_defaults(value, ctx.info_name or "")
        ctx.default_map = {**(ctx.default_map or {}), **vals}
    return value


def preset_opt(command: str):
    """The ``--preset`` option of ``command``; its help lists what each preset sets there."""
    from oprl_cli import presets

    return Annotated[Optional[str], typer.Option(
        "--preset", callback=_apply_preset, is_eager=True,
        help="Named choices applied where no option (or --set field) is given; an option given "
        "wins. " + presets.help_text(command) + " See PAPER_DIFFERENCES.md.")]


InputArg = Annotated[Optional[str], typer.Argument(
    help="Input path; omitted or '-' reads the path from stdin (the previous pipeline step).",
    show_default=False)]


#: the registries whose names help texts list (each domain makes and fills its own)
_REGISTRIES = {"algorithm": ALGORITHM_REGISTRY, "acquisition": ACQUISITION_REGISTRY,
               "task": TASK_REGISTRY}


def builtin_names(what: str) -> str:
    """The built-in names of an extension point for help texts, from its registry (nothing
    heavy is imported): ``algorithm``, ``acquisition`` or ``task``. Installed plugins' names
    are accepted too and listed in error messages."""
    return ", ".join(_REGISTRIES[what].builtin_names())


def _and(names: list[str]) -> str:
    return ", ".join(names[:-1]) + f" and {names[-1]}" if len(names) > 1 else "".join(names)


def algorithm_facts() -> dict[str, str]:
    """What the training commands' help says about each built-in algorithm, read from the
    classes in :data:`oprl_cli.rl.ALGORITHM_REGISTRY` (importing them, and so torch)."""
    from dataclasses import fields

    classes = [ALGORITHM_REGISTRY.get(n) for n in ALGORITHM_REGISTRY.builtin_names()]

    def hidden(c):
        f = {x.name: x.default for x in fields(c.config_class)}
        h = f.get("hidden", f.get("actor_hidden"))
        return ",".join(str(v) for v in h) if isinstance(h, (tuple, list)) else "-"

    def lengths(unit):
        return ", ".join(f"{c.name} {c.default_length:,}" for c in classes if c.unit == unit) \
            or "none built in"

    return {
        "algorithms": ", ".join(c.name for c in classes),
        "continuous_only": _and([c.name for c in classes if not c.discrete_ok]) or "none",
        "iteration_lengths": lengths("iteration"),
        "step_lengths": lengths("step"),
        "checkpoint_every": ", ".join(f"{c.name} {c.checkpoint_every:,} {c.unit}s"
                                      for c in classes),
        "hidden": "; ".join(f"{c.name} {hidden(c)}" for c in classes),
    }


class AlgorithmHelpCommand(TyperCommand):
    """A command whose option help texts carry ``{key}`` fields of :func:`algorithm_facts`,
    filled in when its parameters are first asked for (help, man pages, parsing) rather than at
    import, so that ``oprl --help`` does not import the algorithms."""

    def get_params(self, ctx):
        params = super().get_params(ctx)
        if not getattr(self, "_facts_filled", False):
            facts = algorithm_facts()
            for p in params:
                if isinstance(getattr(p, "help", None), str):
                    for k, v in facts.items():
                        p.help = p.help.replace("{" + k + "}", v)
            self._facts_filled = True
        return params


def read_input_path(arg: str | None, what: str) -> str:
    """The input path: ``arg``, or the last non-empty line of stdin when ``arg`` is None/'-'."""
    if arg not in (None, "-"):
        return str(arg)
    if sys.stdin is None or sys.stdin.isatty():
        raise OprlError(f"no {what} given: pass its path, or pipe the output of the previous "
                        "oprl command into this one")
    lines = [ln.strip() for ln in sys.stdin.read().splitlines() if ln.strip()]
    if not lines:
        raise OprlError(f"no {what} path arrived on stdin: did the previous pipeline step fail?")
    line = lines[-1]
    if line.startswith("{"):
        # a --json upstream: take its "output" (or "path") field
        try:
            obj = json.loads(line)
            line = str(obj.get("output") or obj.get("path") or line)
        except ValueError:
            pass
    return line


def emit(path: str | Path, as_json: bool = False, **fields) -> None:
    """Print what a pipeline consumes: the output path, or a JSON object with ``--json``."""
    if as_json:
        obj = {"output": str(path), **fields}
        sys.stdout.write(strict_dumps(obj) + "\n")
    else:
        sys.stdout.write(f"{path}\n")
    sys.stdout.flush()


def emit_json(obj) -> None:
    sys.stdout.write(strict_dumps(obj) + "\n")
    sys.stdout.flush()


def log(msg: str) -> None:
    """A human-facing line on stderr."""
    console.print(msg)


class RateColumn(ProgressColumn):
    """Units per second (``12.3 it/s``), the task's finished speed once it is done."""

    def __init__(self, unit: str = "it"):
        super().__init__()
        self.unit = unit

    def render(self, task) -> Text:
        speed = task.finished_speed or task.speed
        if speed is None:
            return Text(f"- {self.unit}/s")
        return Text(f"{speed:.3g} {self.unit}/s")


@contextmanager
def progress(transient: bool = True, rate_unit: str | None = None) -> Iterator[Progress]:
    """A rich progress bar on stderr (silent when stderr is not a terminal); ``rate_unit``
    adds a rate column (``4.1 it/s``) before the elapsed time and the ETA."""
    cols = [TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn()]
    if rate_unit:
        cols.append(RateColumn(rate_unit))
    cols += [TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
             TextColumn("{task.fields[info]}")]
    p = Progress(*cols, console=console, transient=transient, disable=not console.is_terminal,
                 speed_estimate_period=60.0)
    with p:
        yield p


def parse_hidden(text: str) -> tuple[int, ...]:
    """``--hidden 512,256``: layer widths (the one parser of the option)."""
    try:
        sizes = tuple(int(t) for t in text.replace(" ", "").split(",") if t)
    except ValueError:
        sizes = ()
    if not sizes or any(s < 1 for s in sizes):
        raise OprlError(f"--hidden must be comma-separated positive widths like 512,256,128,64,32;"
                        f" got '{text}'")
    return sizes


class ProgressLines:
    """Progress for a stderr that is not a terminal (a log file, CI): one line at most every
    ``every_s`` seconds with the count, rate and ETA, so short runs stay quiet (their final
    summary line is enough) and long ones show they are alive. Call it as the bar is updated;
    it does nothing when stderr is a terminal (the live bar shows the same)."""

    def __init__(self, what: str, unit: str, every_s: float = 10.0):
        self.what, self.unit, self.every_s = what, unit, every_s
        self.t0 = time.perf_counter()
        self.start: int | None = None
        self.next_t = self.t0 + every_s
        self.enabled = not console.is_terminal

    def __call__(self, done: int, total: int, info: str = "") -> None:
        if self.start is None:
            self.start = done  # a resumed run starts its rate at the checkpoint
        now = time.perf_counter()
        if not self.enabled or now < self.next_t or done >= total:
            return
        self.next_t = now + self.every_s
        rate = (done - self.start) / max(now - self.t0, 1e-9)
        eta = f"{(total - done) / rate:.0f} s" if rate > 0 else "-"
        log(f"{self.what}: {self.unit} {done}/{total} ({100 * done / total:.0f}%), "
            f"{rate:.3g} {self.unit}s/s, ETA {eta}{'; ' + info if info else ''}")


def check_positive(value: int | float, name: str) -> None:
    if value <= 0:
        raise OprlError(f"{name} must be positive, got {value}")


def training_length(algo_cls, iterations: int | None, steps: int | None) -> int | None:
    """The training length a command was given: --iterations or --steps, whichever unit the
    algorithm's class declares (``unit``); OprlError for the other one."""
    unit, algo = algo_cls.unit, algo_cls.name
    if unit == "iteration" and steps is not None:
        raise OprlError(f"--steps is for {' / '.join(_algos_in('step'))}; {algo} trains in "
                        "--iterations")
    if unit != "iteration" and iterations is not None:
        raise OprlError(f"--iterations is for {' / '.join(_algos_in('iteration'))}; {algo} "
                        "trains in --steps")
    return iterations if unit == "iteration" else steps  # its sign: api._check_length


# ---- where independent trainings of a sweep run (oprl_cli.executors) ---------------------------
ExecutorOpt = Annotated[str, typer.Option(
    "--executor", help="Where the independent trainings run: local (worker processes; "
    "--workers) or ray (Ray tasks, retried when a worker dies; pip install 'oprl[ray]').")]
RayAddressOpt = Annotated[Optional[str], typer.Option(
    "--ray-address", help="With --executor ray: an existing cluster ('auto', "
    "'ray://head:10001'); default: start Ray here with --workers CPUs.")]


def _algos_in(unit: str) -> list[str]:
    return [n for n in ALGORITHM_REGISTRY.builtin_names() if get_algorithm(n).unit == unit] or [unit]


# ---- runs you can watch (oprl_cli.runs) ---------------------------------------------------------
def _tensorboard_installed(value: Optional[Path]) -> Optional[Path]:
    if value is not None:
        from oprl_cli.runs import require

        require()  # one line naming `pip install 'oprl[tensorboard]'`, before any work
    return value


TensorboardOpt = Annotated[Optional[Path], typer.Option(
    "--tensorboard", callback=_tensorboard_installed, metavar="DIR",
    help="Write TensorBoard scalars into DIR/<run>, the run named after the output without "
    "its extension (degradation: DIR/<output>/<training> for each training, and "
    "DIR/<output>/table): losses, held-out accuracy per round, returns, units per second. "
    "`tensorboard --logdir DIR` follows them live. Needs pip install 'oprl[tensorboard]'.",
    show_default=False)]
