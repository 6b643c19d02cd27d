"""Presets: named sets of choices, defined once as data, that ``--preset NAME`` applies.

A preset changes only what the user did not set: an option given on the command line (or a
``--set`` field) always wins over the preset, and the preset wins over oprl's default. Two kinds
of entries:

* ``options``: per command, the value of an option (by its Python parameter name), applied as
  the option's default when ``--preset`` is parsed (``oprl_cli.cli.common.PresetOpt``);
* ``training``: algorithm config fields and training length that depend on the dataset (the
  paper's AWR scales its steps per iteration by each task's rollout length), applied by
  :func:`training` in ``train-policy`` and ``degradation``.

``paper`` makes the choices of the paper's public code where oprl's defaults differ on purpose;
``PAPER_DIFFERENCES.md`` lists every difference, why oprl's default is what it is, and the
measured effect of each.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from oprl_cli.errors import OprlError


@dataclass(frozen=True)
class TaskTraining:
    """The config fields (and training length) of one algorithm on datasets whose name starts
    with ``prefix``."""

    prefix: str
    config: dict
    length: int | None = None
    note: str = ""


@dataclass(frozen=True)
class Preset:
    name: str
    description: str
    #: command name -> {option parameter name: value}
    options: dict[str, dict[str, object]] = field(default_factory=dict)
    #: algorithm -> config fields for every dataset
    training_all: dict[str, dict] = field(default_factory=dict)
    #: algorithm -> per-task config fields / lengths (first matching prefix wins)
    training_by_task: dict[str, tuple[TaskTraining, ...]] = field(default_factory=dict)


def _paper_awr_steps(samples_per_iteration: int) -> dict:
    """The paper's AWR: 500 critic and 1,000 actor steps per iteration for 2,048 rollout samples
    per iteration, scaled by the task's samples per iteration (rounded up, as its code's
    ``int(np.ceil(...))``)."""
    scale = samples_per_iteration / 2048
    return {"critic_steps": math.ceil(500 * scale), "actor_steps": math.ceil(1000 * scale)}


PAPER = Preset(
    name="paper",
    description="the choices of the paper's public code (Shin, Dragan, Brown, TMLR 2023) where "
    "oprl's defaults differ: information-gain temperature 10, raw (unstandardised) reward-model "
    "inputs, per-pair MC-dropout masks when scoring, AWR steps per iteration scaled by the "
    "task's rollout length and trained on the last 50,000 transitions, 1,000 AWR iterations "
    "on halfcheetah, ties between equal acquisition scores going to the first candidate (its "
    "argmax), and the BCQ / BEAR / CQL tables' degradation % with |GT| as denominator",
    options={
        "query": {"acq_beta": 10.0, "normalize_inputs": False, "mc_masks": "per-pair",
                  "tie_break": "first"},
        "learn-reward": {"acq_beta": 10.0, "normalize_inputs": False, "mc_masks": "per-pair",
                         "tie_break": "first"},
        "fit-reward": {"normalize_inputs": False},
        "degradation": {"pct_denominator": "paper"},
    },
    training_all={"awr": {"recent_transitions": 50_000}},
    training_by_task={"awr": (
        # rollout samples per iteration in the paper's code: umaze 2,100, medium 2,400,
        # halfcheetah 3,000 (513 / 1,026, 586 / 1,172, 733 / 1,465 steps)
        TaskTraining("maze2d-umaze", _paper_awr_steps(2100)),
        TaskTraining("maze2d-medium", _paper_awr_steps(2400)),
        TaskTraining("halfcheetah", _paper_awr_steps(3000), length=1000),
    )},
)

PRESETS: dict[str, Preset] = {"paper": PAPER}


def get(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise OprlError(f"unknown preset '{name}'; use one of {', '.join(PRESETS)}") from None


def option_defaults(name: str, command: str) -> dict[str, object]:
    """The option values preset ``name`` gives command ``command`` (an ``oprl`` subcommand)."""
    return dict(get(name).options.get(command, {}))


def task_of(meta: dict | None) -> str:
    """The dataset's task name as presets match it (``maze2d-umaze``, ``halfcheetah-random``,
    a D4RL file's ``maze2d-umaze-v1``...), lower case."""
    meta = meta or {}
    for k in ("task", "name", "minari_id", "env_name"):
        v = meta.get(k)
        if v:
            return str(v).lower().split("/")[-1]
    return ""


def training(name: str | None, algo: str, meta: dict | None) -> tuple[dict, int | None]:
    """``(config fields, training length or None)`` that preset ``name`` gives ``algo`` on a
    dataset with metadata ``meta``; ``({}, None)`` without a preset."""
    if not name:
        return {}, None
    p = get(name)
    cfg = dict(p.training_all.get(algo, {}))
    length = None
    task = task_of(meta)
    for t in p.training_by_task.get(algo, ()):
        if task.startswith(t.prefix):
            cfg.update(t.config)
            length = t.length
            break
    return cfg, length


def describe(name: str) -> str:
    return get(name).description


def _flag(param: str, value) -> str:
    if isinstance(value, bool):
        return {"normalize_inputs": "--raw-inputs" if not value else "--normalize-inputs"}.get(
            param, f"--{param.replace('_', '-')}={value}")
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    return f"--{param.replace('_', '-')} {value}"


def help_text(command: str) -> str:
    """What every preset sets for ``command``, in words (for its ``--preset`` help)."""
    parts = []
    for p in PRESETS.values():
        bits = [_flag(k, v) for k, v in p.options.get(command, {}).items()]
        if command in ("train-policy", "degradation"):
            for algo, cfg in p.training_all.items():
                bits.append(f"{algo}: " + ", ".join(f"{k}={v}" for k, v in cfg.items()))
            for algo, tasks in p.training_by_task.items():
                for t in tasks:
                    cfg = ", ".join(f"{k}={v}" for k, v in t.config.items())
                    ln = f", {t.length} iterations" if t.length else ""
                    bits.append(f"{algo} on {t.prefix}*: {cfg}{ln}")
        if bits:
            parts.append(f"'{p.name}': " + "; ".join(bits) + ".")
    return " ".join(parts) if parts else "(no preset changes this command)."
