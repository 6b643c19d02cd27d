"""Evaluation: roll policies out in the dataset's evaluation environment.

* The environment is rebuilt from the ``eval_env_spec`` the policy file recorded from its
  dataset -- or, when the dataset has none, its ``env_spec`` (Minari's convention, with that
  spec's ``max_episode_steps``) -- (through :func:`oprl_cli.envs.make.make_env`, which knows
  oprl's own envs), or a gymnasium id given with ``env_id``. Episodes last ``eval_episode_steps`` from the dataset's
  metadata (maze2d: 300 / 600 / 800), else the spec's ``max_episode_steps``; a longer
  ``max_steps`` raises the env's time limit to it (the episode is not cut at the old limit).
* Actions are deterministic: the Gaussian mean (clipped to the action bounds) or the most
  likely choice. The uniform random policy draws from the action space with a seeded generator.
* The ground-truth return sums the environment's reward, or a TASK_REWARDS function applied to
  the visited transitions (default: the dataset's ``gt_reward`` where one is recorded, so that
  the evaluation measures exactly what the GT rewards of the dataset measured).
* Episode ``i`` of evaluation seed ``s`` resets its environment with a seed derived from
  ``(s, i)``: results do not depend on how many environments run side by side.
* Scores: raw return, D4RL-normalised ``100 (R - min) / (max - min)`` where the dataset has
  reference scores and the reward summed is the dataset's own (not for a task reward), the paper's ``100 (R - random) / (gt - random)`` when both references are
  given; success rate for mazes (came within ``success_radius`` = 0.5 of the goal).
  Aggregates over units (policy x seed): mean, standard error, interquartile mean.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from oprl_cli.envs.families import recorded_family
from oprl_cli.envs.make import make_env
from oprl_cli.envs.task_rewards import get_task_reward
from oprl_cli.errors import OprlError
from oprl_cli.formats.common import open_h5, peek_kind, sha256_file
from oprl_cli.formats.dataset_type import evaluation_env_spec
from oprl_cli.formats.eval_report import EvalReport, read_eval_report
from oprl_cli.formats.policy import read_policy
from oprl_cli.formats.weights import to_torch_state
from oprl_cli.rl import ALGORITHM_REGISTRY, get_algorithm

SUCCESS_RADIUS = 0.5


# ---- statistics ------------------------------------------------------------------------------

def iqm(x) -> float:
    """Interquartile mean: the mean of the middle 50% of the sorted values, each value being a
    1/n slice of probability mass (so for 3 values (0.25 R1 + R2 + 0.25 R3) / 1.5, the paper's
    formula; for 4k values the mean of the middle 2k)."""
    v = np.sort(np.asarray(x, np.float64).ravel())
    n = v.size
    if n == 0:
        return float("nan")
    edges = np.arange(n + 1) / n
    w = np.clip(np.minimum(edges[1:], 0.75) - np.maximum(edges[:-1], 0.25), 0.0, None)
    return float((w * v).sum() / w.sum())


def standard_error(x) -> float | None:
    v = np.asarray(x, np.float64).ravel()
    if v.size < 2:
        return None
    return float(v.std(ddof=1) / math.sqrt(v.size))


def stats(units, episodes=None) -> dict:
    u = np.asarray(units, np.float64)
    out = {"mean": float(u.mean()) if u.size else None, "se": standard_error(u),
           "iqm": iqm(u) if u.size else None, "units": [float(x) for x in u]}
    if episodes is not None:
        out["episode_se"] = standard_error(episodes)
    return out


def d4rl_score(ret, ref_min, ref_max):
    return 100.0 * (np.asarray(ret, np.float64) - ref_min) / (ref_max - ref_min)


def paper_score(ret, random_return, gt_return):
    """The paper's normalisation: random policy 0, policy trained on the GT reward 100."""
    return 100.0 * (np.asarray(ret, np.float64) - random_return) / (gt_return - random_return)


def summarize(returns: np.ndarray, success: np.ndarray | None, refs: dict) -> dict:
    """Summary of a (U, N) return table; see the `eval-report` format."""
    r = np.asarray(returns, np.float64)
    unit_means = r.mean(axis=1)
    out = {"return": stats(unit_means, r)}
    lo, hi = refs.get("d4rl_min"), refs.get("d4rl_max")
    if lo is not None and hi is not None and hi != lo:
        out["d4rl_score"] = stats(d4rl_score(unit_means, lo, hi), d4rl_score(r, lo, hi))
    rr, gr = refs.get("random_return"), refs.get("gt_return")
    if rr is not None and gr is not None and gr != rr:
        out["score"] = stats(paper_score(unit_means, rr, gr), paper_score(r, rr, gr))
    if success is not None:
        s = np.asarray(success, np.float64)
        out["success_rate"] = stats(s.mean(axis=1), s)
    out["units"] = int(r.shape[0])
    out["episodes_per_unit"] = int(r.shape[1])
    return out


def reference_value(v: str | float | None, what: str) -> float | None:
    """A reference return: a number, or an eval-report file (its mean raw return)."""
    if v is None:
        return None
    if isinstance(v, (int, float)):
        return float(v)
    try:
        return float(v)
    except ValueError:
        pass
    if not Path(v).exists():
        raise OprlError(f"{v}: --{what} is neither a number nor an existing eval-report file")
    rep = read_eval_report(v)
    return float(np.asarray(rep.returns, np.float64).mean(axis=1).mean())


# ---- environments ----------------------------------------------------------------------------

def flat_obs(o) -> np.ndarray:
    """Observations as the datasets store them: a Dict's ``observation`` entry, else flat."""
    if isinstance(o, dict):
        if "observation" in o:
            o = o["observation"]
        else:
            o = np.concatenate([np.ravel(o[k]) for k in sorted(o)])
    return np.asarray(o, np.float32).ravel()


def episode_seed(seed: int, i: int) -> int:
    return int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(i)]).generate_state(1)[0])


@dataclass
class ActionSpace:
    discrete: bool
    n: int  # choices (discrete) or vector size
    low: np.ndarray | None = None
    high: np.ndarray | None = None


def action_space_of(env) -> ActionSpace:
    import gymnasium as gym

    sp = env.action_space
    if isinstance(sp, gym.spaces.Discrete):
        return ActionSpace(True, int(sp.n))
    if isinstance(sp, gym.spaces.Box):
        return ActionSpace(False, int(np.prod(sp.shape)), sp.low.astype(np.float64).ravel(),
                           sp.high.astype(np.float64).ravel())
    raise OprlError(f"the evaluation env's action space {sp} is neither Box nor Discrete")


# ---- rollouts --------------------------------------------------------------------------------

def rollout(act_fn, make, episodes: int, seed: int, max_steps: int, aspace: ActionSpace,
            reward_fn=None, meta: dict | None = None, goal=None,
            success_radius: float = SUCCESS_RADIUS, parallel: int = 16, uniform: bool = False,
            on_episode=None, metric_fn=None, keep_states: bool = False) -> dict:
    """Run ``episodes`` episodes; returns per-episode ``returns``, ``lengths``, ``success``.

    ``act_fn(obs (P, d)) -> actions`` for the active environments; with ``uniform`` the actions
    are drawn uniformly from the action space instead (one seeded generator per episode).
    ``reward_fn(obs, acts, next_obs, meta) -> (T,)`` replaces the env reward when given.
    ``metric_fn(states (T + 1, d), meta) -> {name: float}`` (a task's behaviour metric, see
    :mod:`oprl_cli.envs.behaviours`) is applied to each episode's visited states (the first
    observation, then the state after every step); the result's ``metrics`` maps each name to
    a per-episode array. With ``keep_states`` the result's ``states`` lists each episode's
    visited states ``(T + 1, d)`` (for drawing rollouts).
    """
    returns = np.zeros(episodes)
    metrics: dict[str, np.ndarray] = {}
    lengths = np.zeros(episodes, np.int64)
    success = np.zeros(episodes, bool) if goal is not None else None
    states_out: list = [None] * episodes
    record = reward_fn is not None or metric_fn is not None or keep_states
    goal_a = None if goal is None else np.asarray(goal, np.float64).ravel()[:2]
    envs = [make() for _ in range(min(parallel, episodes))]
    try:
        for start in range(0, episodes, len(envs)):
            idx = list(range(start, min(start + len(envs), episodes)))
            obs, rngs, traj = [], [], []
            for k, i in enumerate(idx):
                s = episode_seed(seed, i)
                o, _ = envs[k].reset(seed=s)
                envs[k].action_space.seed(s)
                rngs.append(np.random.default_rng(s))
                obs.append(flat_obs(o))
                traj.append({"o": [], "a": [], "n": [], "r": []})
                if goal_a is not None and np.linalg.norm(obs[-1][:2] - goal_a) <= success_radius:
                    success[i] = True
            active = list(range(len(idx)))
            t = 0
            while active and t < max_steps:
                if uniform:
                    acts = [_uniform(aspace, rngs[k]) for k in active]
                else:
                    a = act_fn(np.stack([obs[k] for k in active]))
                    acts = [_clip(aspace, a[j]) for j in range(len(active))]
                still = []
                for j, k in enumerate(active):
                    i = idx[k]
                    o2, r, term, trunc, _ = envs[k].step(acts[j])
                    o2 = flat_obs(o2)
                    tr = traj[k]
                    if record:
                        tr["o"].append(obs[k])
                        tr["a"].append(acts[j])
                        tr["n"].append(o2)
                    if reward_fn is None:
                        returns[i] += float(r)
                    lengths[i] += 1
                    if goal_a is not None and np.linalg.norm(o2[:2] - goal_a) <= success_radius:
                        success[i] = True
                    obs[k] = o2
                    if not (term or trunc):
                        still.append(k)
                active = still
                t += 1
            if record:
                for k, i in enumerate(idx):
                    tr = traj[k]
                    if keep_states:
                        states_out[i] = np.stack(tr["o"][:1] + tr["n"]) if tr["o"] else \
                            np.asarray(obs[k])[None]
                    if reward_fn is not None and tr["o"]:
                        rew = reward_fn(np.stack(tr["o"]), np.asarray(tr["a"]), np.stack(tr["n"]),
                                        meta or {})
                        returns[i] = float(np.asarray(rew, np.float64).sum())
                    if metric_fn is not None:
                        states = np.stack(tr["o"][:1] + tr["n"]) if tr["o"] else \
                            np.zeros((0, 0), np.float32)
                        for name, v in metric_fn(states, meta or {}).items():
                            metrics.setdefault(name, np.full(episodes, np.nan))[i] = float(v)
            if on_episode is not None:
                on_episode(len(idx))
    finally:
        for e in envs:
            e.close()
    out = {"returns": returns, "lengths": lengths, "success": success, "metrics": metrics}
    if keep_states:
        out["states"] = states_out
    return out


def _clip(aspace: ActionSpace, a):
    if aspace.discrete:
        return int(a)
    a = np.asarray(a, np.float64).reshape(-1)
    return np.clip(a, aspace.low, aspace.high).astype(np.float32)


def _uniform(aspace: ActionSpace, rng: np.random.Generator):
    if aspace.discrete:
        return int(rng.integers(aspace.n))
    low = np.where(np.isfinite(aspace.low), aspace.low, -1.0)
    high = np.where(np.isfinite(aspace.high), aspace.high, 1.0)
    return rng.uniform(low, high).astype(np.float32)


# ---- the whole evaluation --------------------------------------------------------------------

@dataclass
class Evaluated:
    """Something to roll out: a loaded policy, or the uniform random policy."""

    label: str
    act_fn: object | None  # None: uniform random
    obs_dim: int | None
    act_dim: int | None
    discrete: bool | None
    env_spec: dict | None
    meta: dict
    info: dict  # goes to the report's `policies` entry


def _reports_success(meta: dict) -> bool:
    """Whether the dataset's family has a goal to reach (maze); a dataset recording no family
    reports success whenever its metadata has a ``goal`` (as before families existed)."""
    fam = recorded_family(meta)
    return fam.success if fam is not None else True


def rebuild_policy(algo: str, desc: dict):
    """The policy network a policy file describes: its algorithm's ``policy_class``.

    A file of an algorithm that is not registered (a plugin no longer installed) falls back to
    oprl's own networks by the description's ``kind``.
    """
    # lazy: rl.policy imports torch; evaluation of uniform policies and the API need none
    from oprl_cli.rl.policy import policy_from_config

    if algo in ALGORITHM_REGISTRY:
        return get_algorithm(algo).policy_class.from_config(desc)
    return policy_from_config(desc)


#: the command that writes each oprl file kind (for "eval wants a policy" messages)
MADE_BY = {"dataset": "oprl collect", "pool": "oprl pool", "queries": "oprl query",
           "labels": "oprl label", "reward-model": "oprl fit-reward",
           "eval-report": "oprl eval", "policy": "oprl train-policy"}


def _check_is_policy(path: str | Path) -> None:
    """OprlError saying what ``path`` is and what eval wants, for a dataset (a Minari folder,
    a D4RL-style or oprl dataset file) or another oprl file given where a policy is wanted."""
    p = Path(path)
    want = ("eval rolls out a policy file made by `oprl train-policy DATASET -o policy.h5`; "
            "to evaluate a uniform random policy in this dataset's env, add --uniform-random")
    if p.is_dir():
        if (p / "data" / "main_data.hdf5").exists() or (p / "main_data.hdf5").exists():
            raise OprlError(f"{path}: is a dataset folder (Minari, as `oprl collect` writes), "
                            f"not a policy; {want}")
        return
    if not p.is_file():
        return
    try:
        kind = peek_kind(p)
        if kind is None:  # a D4RL-style flat file has no kind
            with open_h5(p) as h5:
                kind = "dataset" if "observations" in h5 and "actions" in h5 else None
    except (OprlError, OSError):
        return  # read_policy says what is wrong with the file
    if kind == "dataset":
        raise OprlError(f"{path}: is a dataset file, not a policy; {want}")
    if kind is not None and kind != "policy":
        made = f" (made by `{MADE_BY[kind]}`)" if kind in MADE_BY else ""
        raise OprlError(f"{path}: is an oprl '{kind}' file{made}, not a policy; eval rolls out "
                        "a policy file made by `oprl train-policy`")


def load_policy(path: str | Path) -> Evaluated:
    _check_is_policy(path)
    pf = read_policy(path)
    try:
        actor = rebuild_policy(pf.algo, pf.policy)
    except (TypeError, KeyError, ValueError) as e:
        raise OprlError(f"{path}: its policy description cannot be rebuilt ({e}); re-create "
                        "the file with `oprl train-policy`") from e
    try:
        actor.load_state_dict(to_torch_state(pf.actor_state))
    except RuntimeError as e:
        raise OprlError(f"{path}: the actor weights do not fit its recorded architecture "
                        f"({str(e).splitlines()[0]}); re-create the file") from e
    actor.eval()
    spaces = pf.spaces or {}
    return Evaluated(label=Path(path).name, act_fn=actor.act, obs_dim=int(pf.policy["obs_dim"]),
                     act_dim=int(pf.policy["act_dim"]),
                     discrete=bool(spaces.get("discrete", pf.policy["kind"] == "categorical")),
                     env_spec=pf.eval_env_spec or evaluation_env_spec(pf.dataset_meta),
                     meta=pf.dataset_meta,
                     info={"path": str(path), "sha256": sha256_file(path), "algo": pf.algo,
                           "dataset": pf.dataset, "dataset_sha256": pf.dataset_sha256,
                           "reward": (pf.dataset_meta or {}).get("reward"),
                           "training": pf.training})


def uniform_policy(env_spec: dict | None, meta: dict, label: str = "uniform-random") -> Evaluated:
    return Evaluated(label=label, act_fn=None, obs_dim=None, act_dim=None, discrete=None,
                     env_spec=env_spec, meta=meta, info={"path": None, "algo": "uniform-random"})


def resolve_reward(task: str | None, meta: dict):
    """(label, reward_fn or None) for --task, defaulting to the dataset's gt_reward.

    The task's behaviour metric, where it has one, is :func:`resolve_metric`'s."""
    if task in ("env", "environment"):
        return "env", None
    name = task
    if name is None:
        name = (meta or {}).get("gt_reward")
        if not name or name in ("env", "environment"):  # the dataset's GT is the env reward
            return "env", None
    tr = get_task_reward(name)
    return f"task:{name}", tr.fn


def resolve_metric(reward_label: str):
    """The behaviour metric of the task a report sums (``task:<name>``), or None."""
    if not reward_label.startswith("task:"):
        return None
    return getattr(get_task_reward(reward_label[5:]), "metric", None)


def evaluate(targets: list[Evaluated], *, episodes: int = 10, seeds=(0,), env_id: str | None = None,
             task: str | None = None, max_steps: int | None = None,
             random_return=None, gt_return=None, success_radius: float = SUCCESS_RADIUS,
             progress=None) -> EvalReport:
    """Evaluate each target under each seed; returns the report (summary filled in)."""
    if episodes <= 0:
        raise OprlError(f"--episodes must be positive, got {episodes}")
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise OprlError("no evaluation seeds given")
    first = targets[0]
    spec = first.env_spec
    meta = dict(first.meta or {})
    if env_id is None and not spec:
        where = first.info.get("path") or first.info.get("dataset") or "the policy"
        raise OprlError(f"{where}: its dataset records no evaluation environment (no "
                        "eval_env_spec, nor an env_spec to fall back on); pass --env ID (a "
                        "gymnasium id)")
    if env_id is None:
        for t in targets[1:]:
            if t.env_spec and t.env_spec.get("id") != spec.get("id"):
                raise OprlError(f"{t.info.get('path')}: was trained for env "
                                f"{t.env_spec.get('id')}, the others for {spec.get('id')}; "
                                "evaluate them separately or pass --env")

    def make():
        return make_env(None if env_id else spec, env_id)

    probe = make()
    try:
        aspace = action_space_of(probe)
        o, _ = probe.reset(seed=0)
        obs_dim = flat_obs(o).size
        env_desc = _spec_json(probe, spec, env_id)
        env_max = getattr(getattr(probe, "spec", None), "max_episode_steps", None)
    finally:
        probe.close()
    for t in targets:
        if t.act_fn is None:
            continue
        name = t.info.get("path")
        if t.obs_dim != obs_dim:
            raise OprlError(f"{name}: policy takes {t.obs_dim}-dimensional observations, the "
                            f"env {env_desc.get('id')} gives {obs_dim}; evaluate it in the env "
                            "of its dataset")
        if bool(t.discrete) != aspace.discrete or t.act_dim != aspace.n:
            def kind(n, disc):
                return f"{n} discrete actions" if disc else f"{n}-dimensional actions"

            want, have = kind(aspace.n, aspace.discrete), kind(t.act_dim, t.discrete)
            raise OprlError(f"{name}: policy has {have}, the env {env_desc.get('id')} takes "
                            f"{want}; evaluate it in the env of its dataset")
    steps = max_steps or (meta.get("eval_episode_steps") if env_id is None else None) \
        or (spec or {}).get("max_episode_steps") or env_max or 1000
    steps = int(steps)
    if env_max is not None and steps > env_max:
        # the episode length is `steps`: the env's own time limit must not cut it short (an
        # open-maze policy evaluated for 300 steps in an env registered with 150)
        def make():
            return make_env(None if env_id else spec, env_id, max_episode_steps=steps)
    reward_label, reward_fn = resolve_reward(task, meta)
    metric_fn = resolve_metric(reward_label)
    goal = meta.get("goal") if env_id is None and _reports_success(meta) else None
    refs = {"d4rl_min": meta.get("ref_min_score"), "d4rl_max": meta.get("ref_max_score"),
            "random_return": reference_value(random_return, "random-return"),
            "gt_return": reference_value(gt_return, "gt-return"),
            "success_radius": success_radius if goal is not None else None}
    if env_id is not None and spec:
        # --env replaces the env the dataset recorded: the dataset's references may not apply
        # (a dataset that records none, such as a D4RL flat file, keeps its references)
        refs["d4rl_min"] = refs["d4rl_max"] = None
    if reward_label != resolve_reward(None, meta)[0]:
        # D4RL's reference scores are returns of the dataset's own reward: a task reward
        # (--task orbit-ccw) or --task env on a dataset whose ground truth is a task has none
        refs["d4rl_min"] = refs["d4rl_max"] = None
    rows_r, rows_l, rows_s, up, us = [], [], [], [], []
    rows_m: dict[str, list[np.ndarray]] = {}
    for pi, t in enumerate(targets):
        for s in seeds:
            out = rollout(t.act_fn, make, episodes, s, steps, aspace, reward_fn, meta, goal,
                          success_radius, uniform=t.act_fn is None, on_episode=progress,
                          metric_fn=metric_fn)
            rows_r.append(out["returns"])
            for name, v in out["metrics"].items():
                rows_m.setdefault(name, []).append(v)
            rows_l.append(out["lengths"])
            if out["success"] is not None:
                rows_s.append(out["success"])
            up.append(pi)
            us.append(s)
    rep = EvalReport(returns=np.stack(rows_r), lengths=np.stack(rows_l),
                     unit_policy=np.asarray(up, np.int64), unit_seed=np.asarray(us, np.int64),
                     policies=[t.info for t in targets], env=env_desc, reward=reward_label,
                     episode_steps=steps, references=refs,
                     success=np.stack(rows_s) if rows_s else None)
    rep.summary = summarize(rep.returns, rep.success, refs)
    if rows_m:
        rep.summary["behaviour"] = {name: stats(np.stack(v).mean(axis=1), np.stack(v))
                                    for name, v in rows_m.items()}
    return rep


def trajectories(target: Evaluated, *, episodes: int = 1, seed: int = 0,
                 max_steps: int | None = None, task: str | None = None) -> dict:
    """Roll one target out as :func:`evaluate` does (the same env, episode length, episode
    seeds and deterministic actions: episode ``i`` is episode ``i`` of ``oprl eval --seeds
    SEED``) and keep the visited states: :func:`rollout`'s result with ``states``."""
    if episodes <= 0:
        raise OprlError(f"--episodes must be positive, got {episodes}")
    spec, meta = target.env_spec, dict(target.meta or {})
    if not spec:
        raise OprlError(f"{target.info.get('path')}: its dataset records no evaluation "
                        "environment; re-create the dataset with `oprl collect`")

    def make():
        return make_env(spec)

    probe = make()
    try:
        aspace = action_space_of(probe)
        o, _ = probe.reset(seed=0)
        obs_dim = flat_obs(o).size
        env_max = getattr(getattr(probe, "spec", None), "max_episode_steps", None)
    finally:
        probe.close()
    if target.act_fn is not None and target.obs_dim != obs_dim:
        raise OprlError(f"{target.info.get('path')}: policy takes {target.obs_dim}-dimensional "
                        f"observations, its env gives {obs_dim}; re-train it")
    steps = int(max_steps or meta.get("eval_episode_steps") or spec.get("max_episode_steps")
                or env_max or 1000)
    if env_max is not None and steps > env_max:  # as in evaluate: not cut at the env's limit
        def make():
            return make_env(spec, max_episode_steps=steps)
    reward_label, reward_fn = resolve_reward(task, meta)
    goal = meta.get("goal") if _reports_success(meta) else None
    out = rollout(target.act_fn, make, episodes, seed, steps, aspace, reward_fn, meta, goal,
                  uniform=target.act_fn is None, metric_fn=resolve_metric(reward_label),
                  keep_states=True)
    out["reward"] = reward_label
    out["episode_steps"] = steps
    return out


def _spec_json(env, spec: dict | None, env_id: str | None) -> dict:
    if spec and not env_id:
        return dict(spec)
    s = getattr(env, "spec", None)
    if s is None:
        return {"id": env_id}
    return {"id": s.id, "entry_point": s.entry_point if isinstance(s.entry_point, str) else None,
            "kwargs": _safe_json(s.kwargs), "max_episode_steps": s.max_episode_steps}


def _safe_json(o):
    try:
        json.dumps(o)
        return o
    except TypeError:
        return {k: str(v) for k, v in (o or {}).items()}
