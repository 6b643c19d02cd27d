"""`oprl eval`: roll policies out in their dataset's evaluation env; write an eval-report."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from oprl_cli.cli.app import app
from oprl_cli.cli.common import builtin_names
from oprl_cli.cli.common import (ForceOpt, JsonOpt, OutputOpt, console, emit, progress,
                                 read_input_path)
from oprl_cli.errors import OprlError


def parse_seeds(text: str) -> list[int]:
    """``0,1,2`` or ``0-4`` (inclusive) or a mix: ``0-2,10``."""
    out: list[int] = []
    for part in str(text).replace(" ", "").split(","):
        if not part:
            continue
        try:
            if "-" in part[1:]:
                a, b = part.split("-", 1) if not part.startswith("-") else (part, part)
                lo, hi = int(a), int(b)
                if hi < lo:
                    raise ValueError
                out.extend(range(lo, hi + 1))
            else:
                out.append(int(part))
        except ValueError as e:
            raise OprlError(f"--seeds {text}: expected seeds like 0,1,2 or 0-4") from e
    if not out:
        raise OprlError(f"--seeds {text}: no seeds given")
    return out


def _fmt(x, digits=2):
    return "-" if x is None else f"{x:.{digits}f}"


def report_table(rep) -> Table:
    s = rep.summary
    t = Table(title=f"{rep.env.get('id')}  reward={rep.reward}  {s['episodes_per_unit']} "
              f"episodes x {s['units']} units, {rep.episode_steps} steps", title_justify="left")
    t.add_column("policy")
    t.add_column("seed", justify="right")
    t.add_column("return", justify="right")
    has_d4 = "d4rl_score" in s
    has_sc = "score" in s
    has_su = "success_rate" in s
    if has_d4:
        t.add_column("D4RL score", justify="right")
    if has_sc:
        t.add_column("score (rand=0, GT=100)", justify="right")
    if has_su:
        t.add_column("success", justify="right")
    beh = s.get("behaviour") or {}
    for name in beh:
        t.add_column(name, justify="right")
    n_units = rep.returns.shape[0]
    for u in range(n_units):
        pol = rep.policies[int(rep.unit_policy[u])]
        name = Path(pol["path"]).name if pol.get("path") else pol.get("algo", "?")
        row = [name, str(int(rep.unit_seed[u])), _fmt(s["return"]["units"][u])]
        if has_d4:
            row.append(_fmt(s["d4rl_score"]["units"][u], 1))
        if has_sc:
            row.append(_fmt(s["score"]["units"][u], 1))
        if has_su:
            row.append(f"{100 * s['success_rate']['units'][u]:.0f}%")
        row += [_fmt(beh[name]["units"][u]) for name in beh]
        t.add_row(*row, end_section=u == n_units - 1)
    for stat in ("mean", "iqm"):
        row = [f"[bold]{stat}[/bold]", "", _pm(s["return"], stat)]
        if has_d4:
            row.append(_pm(s["d4rl_score"], stat, 1))
        if has_sc:
            row.append(_pm(s["score"], stat, 1))
        if has_su:
            v = s["success_rate"][stat]
            row.append("-" if v is None else f"{100 * v:.0f}%")
        row += [_pm(beh[name], stat) for name in beh]
        t.add_row(*row)
    return t


def _pm(d: dict, stat: str, digits=2) -> str:
    v = d.get(stat)
    if v is None:
        return "-"
    if stat == "mean":
        se = d.get("se") if d.get("se") is not None else d.get("episode_se")
        return f"{v:.{digits}f} ± {se:.{digits}f}" if se is not None else f"{v:.{digits}f}"
    return f"{v:.{digits}f}"


def _target_for_random(path: str):
    """The uniform-random policy in the env of a policy file or a dataset."""
    from oprl_cli.api import uniform_random_target

    return uniform_random_target(path)


@app.command("eval")
def eval_cmd(
    policies: Annotated[Optional[list[str]], typer.Argument(
        help="Policy files (one per training seed, say); omitted or '-' reads one path from "
        "stdin. With --uniform-random: a policy or dataset naming the env.",
        show_default=False)] = None,
    env: Annotated[Optional[str], typer.Option(
        "--env", help="A gymnasium id to evaluate in instead of the dataset's recorded "
        "evaluation env.")] = None,
    task: Annotated[Optional[str], typer.Option(
        "--task", help="Sum this task reward over the visited transitions: " +
        builtin_names("task") + " or an installed plugin's (entry points oprl.tasks); 'env' "
        "sums the env's reward. Default: the dataset's gt_reward, else the env's reward.")]
        = None,
    episodes: Annotated[int, typer.Option("--episodes", "-n", help="Episodes per policy and "
                                          "seed.")] = 10,
    seeds: Annotated[str, typer.Option("--seeds", help="Evaluation seeds: 0,1,2 or 0-4. Each "
                                       "(policy, seed) is one unit of the mean / SE / IQM.")] = "0",
    max_steps: Annotated[Optional[int], typer.Option(
        "--max-steps", help="Episode length (default: the dataset's eval_episode_steps, else "
        "the env's time limit).")] = None,
    random_return: Annotated[Optional[str], typer.Option(
        "--random-return", help="Return of a random policy (a number or an eval-report file): "
        "the paper's score 0.")] = None,
    gt_return: Annotated[Optional[str], typer.Option(
        "--gt-return", help="Return of the policy trained on the ground-truth reward (a "
        "number or an eval-report file): the paper's score 100.")] = None,
    uniform_random: Annotated[bool, typer.Option(
        "--uniform-random", help="Evaluate a uniform random policy (seeded) in the env of the "
        "given policy or dataset.")] = False,
    output: OutputOpt = None,
    force: ForceOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Roll POLICY out with deterministic actions, sum the ground-truth reward and report the
    raw return, the D4RL-normalised score (where the dataset has reference scores), the paper's
    score (with --random-return and --gt-return) and, for mazes, the success rate."""
    from oprl_cli import api

    paths = [p for p in (policies or []) if p != "-"]
    if not paths:
        paths = [read_input_path(None, "policy")]
    seed_list = parse_seeds(seeds)
    n_targets = 1 if uniform_random else len(paths)
    with progress() as p:
        task_id = p.add_task("evaluating", total=episodes * len(seed_list) * n_targets, info="")
        res = api.evaluate(paths, output, episodes=episodes, seeds=seed_list, env=env,
                           task=task, max_steps=max_steps, random_return=random_return,
                           gt_return=gt_return, uniform_random=uniform_random, force=force,
                           progress=lambda n: p.advance(task_id, n))
    rep, path = res.report, res.path
    console.print(report_table(rep))
    emit(path, as_json, summary=rep.summary, reward=rep.reward, env=rep.env.get("id"),
         episode_steps=rep.episode_steps)
