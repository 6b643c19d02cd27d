"""The `eval-report` kind: ground-truth returns of policies rolled out in an environment.

One row per *unit*: a (policy, evaluation seed) pair; one column per episode. The summary
(mean, standard error and interquartile mean over units of the raw return, the D4RL-normalised
score, the paper's normalised score and the success rate) is stored as JSON so that other
commands (``oprl eval --gt-return report.h5``, ``oprl degradation``) can read the numbers back.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from oprl_cli.errors import FormatError
from oprl_cli.formats.common import (Provenance, create_h5, json_attr, jsonable, open_kind,
                                     read_array, read_provenance, str_attr)
from oprl_cli.formats.schema import Attr, Field, Schema

SCHEMA = Schema(
    kind="eval-report",
    version=1,
    fields=(
        Field("returns", "float64", "(U, N)", "ground-truth return of each episode; row = unit "
              "(policy x evaluation seed), column = episode"),
        Field("lengths", "int64", "(U, N)", "steps of each episode"),
        Field("success", "bool", "(U, N)", "the episode came within `success_radius` of the "
              "goal at some step (mazes only)", required=False),
        Field("unit_policy", "int64", "(U,)", "index into the `policies` attribute"),
        Field("unit_seed", "int64", "(U,)", "evaluation seed of the unit"),
    ),
    attrs=(
        Attr("policies", "json", "list of evaluated policies: `path`, `sha256`, `algo`, "
             "`dataset`, `reward` (how its training rewards were made); `algo` = "
             "`uniform-random` for the random policy"),
        Attr("env", "json", "the evaluation environment: gymnasium EnvSpec as JSON"),
        Attr("reward", "str", "what was summed: `env` (the environment's reward) or "
             "`task:<name>` (a TASK_REWARDS function on the visited states)"),
        Attr("episode_steps", "int", "maximum steps per episode"),
        Attr("deterministic", "int", "1: the policy's mean / most likely action was taken"),
        Attr("references", "json", "`d4rl_min` / `d4rl_max` (D4RL reference scores), "
             "`random_return` / `gt_return` (the paper's 0 and 100), `success_radius`; null "
             "where unknown"),
        Attr("summary", "json", "per metric (`return`, `d4rl_score`, `score`, `success_rate`): "
             "`mean`, `se` (standard error over units; null for one unit), `iqm` "
             "(interquartile mean over units), `episode_se`, `units` (per-unit means); "
             "`behaviour` (when the summed task has a behaviour metric): the same statistics "
             "per metric name, e.g. `revolutions`, `region_share`, `steps`"),
    ),
)


@dataclass
class EvalReport:
    returns: np.ndarray  # (U, N) float64
    lengths: np.ndarray  # (U, N) int64
    unit_policy: np.ndarray  # (U,) int64
    unit_seed: np.ndarray  # (U,) int64
    policies: list[dict]
    env: dict
    reward: str
    episode_steps: int
    references: dict
    summary: dict = field(default_factory=dict)
    success: np.ndarray | None = None  # (U, N) bool
    deterministic: bool = True
    provenance: dict = field(default_factory=dict)
    path: str = ""


def write_eval_report(rep: EvalReport, path: str | os.PathLike, prov: Provenance) -> Path:
    attrs = {"policies": rep.policies, "env": rep.env, "reward": rep.reward,
             "episode_steps": int(rep.episode_steps), "deterministic": int(rep.deterministic),
             "references": json.dumps(jsonable(rep.references)),
             "summary": json.dumps(jsonable(rep.summary))}
    path = Path(path)
    with create_h5(path, SCHEMA, prov, attrs) as h5:
        h5.create_dataset("returns", data=np.asarray(rep.returns, np.float64))
        h5.create_dataset("lengths", data=np.asarray(rep.lengths, np.int64))
        h5.create_dataset("unit_policy", data=np.asarray(rep.unit_policy, np.int64))
        h5.create_dataset("unit_seed", data=np.asarray(rep.unit_seed, np.int64))
        if rep.success is not None:
            h5.create_dataset("success", data=np.asarray(rep.success, bool))
    return path


def read_eval_report(path: str | os.PathLike) -> EvalReport:
    p = str(path)
    with open_kind(path, SCHEMA) as (h5, bound):
        pols = json_attr(h5, "policies", [])
        up = h5["unit_policy"][()]
        if len(up) and (up.min() < 0 or up.max() >= len(pols)):
            raise FormatError(p, "unit_policy points outside the policies list",
                              "the file is inconsistent; re-create it with `oprl eval`")
        if bound.get("U", 0) == 0:
            raise FormatError(p, "holds no evaluation units", "re-run `oprl eval`")
        return EvalReport(
            returns=read_array(h5, "returns", p, np.float64),
            lengths=h5["lengths"][()].astype(np.int64), unit_policy=up.astype(np.int64),
            unit_seed=h5["unit_seed"][()].astype(np.int64), policies=pols,
            env=json_attr(h5, "env", {}) or {}, reward=str_attr(h5, "reward", "env"),
            episode_steps=int(h5.attrs["episode_steps"]),
            references=json_attr(h5, "references", {}) or {},
            summary=json_attr(h5, "summary", {}) or {},
            success=h5["success"][()].astype(bool) if "success" in h5 else None,
            deterministic=bool(int(h5.attrs["deterministic"])),
            provenance=read_provenance(h5), path=p)



def describe(h5, path: str) -> dict:
    """Extra fields for `oprl info` (called with the open, validated file)."""
    s = json_attr(h5, "summary", {}) or {}
    env = json_attr(h5, "env", {}) or {}
    out = {"eval_env": env.get("id"), "reward_summed": str_attr(h5, "reward"),
           "episode_steps": int(h5.attrs["episode_steps"])}
    for k in ("return", "d4rl_score", "score", "success_rate"):
        if k in s and s[k].get("mean") is not None:
            se = s[k].get("se")
            out[k] = f"mean {s[k]['mean']:.4g}" + (f" ± {se:.3g}" if se is not None else "") + \
                f"  iqm {s[k]['iqm']:.4g}"
    return out
