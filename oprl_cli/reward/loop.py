"""The active reward-learning loop in one process (``oprl learn-reward``).

Round 0 asks ``initial`` random pairs (the paper's random initial queries) and fits a reward
model from scratch for ``epochs_initial`` epochs. Each of the ``rounds`` active rounds then
picks ``per_round`` queries with the acquisition function, has the teacher answer them, and
refits for ``epochs_round`` epochs on all labels, warm-started from the previous model (the
paper: 5 epochs on the initial pairs, then 1 epoch per round).

It writes exactly what the separate commands would, with the same seeds (round ``r`` uses
``seed + r`` for its query, its labels and its fit; the pool uses ``seed``):

========================  ==========================================================
``pool.h5``               ``oprl pool DATASET --seed S`` (unless a pool was given)
``queries-RR.h5``         ``oprl query POOL --model reward.h5 --labels labels.h5 --seed S+r``
``labels.h5``             ``oprl label --oracle queries-RR.h5 -o labels.h5 --seed S+r``
``reward.h5``             ``oprl fit-reward labels.h5 --init reward.h5 --epochs 1 --seed S+r``
                          (``--batch-size 1``, learn-reward's default; round 0: ``--epochs 5``
                          without ``--init``)
``reward-RR.h5``          each round's model (with ``keep_models``)
``summary.json``          per round: labels, held-out accuracy, timings, the queries
========================  ==========================================================

``examples/active_loop.sh`` runs the same loop with the separate commands.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from oprl_cli.errors import OprlError
from oprl_cli.formats.common import Provenance, atomic_path, current_command, strict_dumps
from oprl_cli.formats.labels import Labels, read_labels
from oprl_cli.formats.queries import Queries
from oprl_cli.reward.select import SearchResult, parse_acquisition
from oprl_cli.reward.teachers import TeacherConfig, teach, teacher_rewards


def model_kind_for(acq: str, kind: str | None = None) -> str:
    """Reward model kind an acquisition needs (``random`` takes ``kind``, default ensemble)."""
    need, _ = parse_acquisition(acq)
    if need is not None and kind is not None and kind != need:
        raise OprlError(f"--acq {acq} scores with a {need} model but --kind is {kind}; drop "
                        f"--kind or pick a {kind} acquisition")
    return need or kind or "ensemble"


def fit_for_acquisition(ds, labels, acq: str, seed: int, config=None, labels_path=None):
    """The uncertainty model an acquisition needs, fitted from ``labels`` as ``oprl fit-reward``
    would (its defaults, with the kind the acquisition implies)."""
    from oprl_cli.reward.fit import fit_reward
    from oprl_cli.reward.model import RewardConfig

    kind = model_kind_for(acq)
    cfg = dataclasses.replace(config or RewardConfig(), kind=kind)
    model, metrics = fit_reward(ds, labels, cfg, seed=seed, labels_path=labels_path)
    return model, metrics


@dataclass
class Scorer:
    """What :func:`scorer_for` decided: the ``model`` that scores (None: a random round), the
    acquisition ``used`` (``random`` when no model could be had), how the model was obtained
    (``source``: "given", "fitted", or None) and a line for people (``note``)."""

    model: object | None
    used: str
    requested: str
    source: str | None
    description: str | None  # the queries' `model` attribute: a path, "fitted from ...", None
    note: str = ""


def usable_labels(labels) -> int:
    """Answers that can train a model: everything but skips."""
    return 0 if labels is None else len(labels) - labels.counts()["skipped"]


def scorer_for(acq: str, ds, *, model=None, model_ref: str | None = None, labels=None,
               labels_ref: str | None = None, seed: int = 0, config=None) -> Scorer:
    """THE rule for "this acquisition needs a reward model": which model scores the pairs.

    An acquisition that scores with a reward model (every one but ``random``) gets it by the
    first of these that applies:

    1. the ``model`` given (it must be of the acquisition's posterior kind and fit ``ds``);
    2. else a model fitted from the ``labels`` given, as ``oprl fit-reward`` would (its
       defaults, or ``config``, with the kind the acquisition needs), when they hold at least
       one usable (not skipped) answer;
    3. else none: the round asks uniformly random pairs (the paper's random initial queries),
       and the queries record ``acquisition = random``, ``requested_acquisition = acq``.

    ``oprl query``, the ``learn-reward`` loop (its round 0 is case 3, every later round case 1)
    and live labelling (``label --interactive --active``) all decide with this function.
    """
    from oprl_cli.checks import check_model_fits
    from oprl_cli.reward.acquisition import get_acquisition
    from oprl_cli.reward.select import check_model_for

    a = get_acquisition(acq)
    if not a.needs_model:
        return Scorer(None, acq, acq, None, None)
    if model is not None:
        check_model_fits(model, ds, model_ref)
        check_model_for(acq, model, model_ref)
        return Scorer(model, acq, acq, "given", str(model_ref) if model_ref else None)
    n = usable_labels(labels)
    if n > 0:
        where = labels_ref or "the labels"
        m, _ = fit_for_acquisition(ds, labels, acq, seed, config=config, labels_path=labels_ref)
        return Scorer(m, acq, acq, "fitted", f"fitted from {where}",
                      f"fitting a {a.posterior} model from the {len(labels)} labels in {where} "
                      "(as fit-reward would; pass --model to reuse one)")
    why = "no labels yet" if labels is None or len(labels) == 0 else \
        "no usable labels yet (all skipped)"
    return Scorer(None, "random", acq, None, None,
                  f"{why}: this round asks random pairs (the paper's random initial queries); "
                  f"{acq} scores once there is a model or labels")


def queries_from_search(res: SearchResult, pool, pool_path, model_desc: str | None,
                        requested: str, labels_path: str | None) -> Queries:
    sa, sb, ln = pool.pair_rows(res.idx)
    search_info = res.summary()
    search_info["labels"] = labels_path
    return Queries(pool=str(pool_path), pool_sha256=pool.sha256, dataset=pool.dataset,
                   dataset_sha256=pool.dataset_sha256, pair_index=res.idx, start_a=sa,
                   start_b=sb, length=ln, score=res.scores, acquisition=res.acquisition,
                   model=model_desc, requested_acquisition=requested, search=search_info)


def oracle_labels(ds, queries: Queries, teacher: TeacherConfig, seed: int,
                  pool_sha256: str | None = None) -> Labels:
    """A simulated teacher's answers to ``queries`` as a :class:`Labels` (not yet written)."""
    lab = teach(ds, teacher, queries.start_a, queries.start_b, queries.length, seed)
    now = time.time()
    return Labels(dataset=queries.dataset, dataset_sha256=queries.dataset_sha256,
                  pool_sha256=pool_sha256 if pool_sha256 is not None else queries.pool_sha256,
                  start_a=queries.start_a, start_b=queries.start_b, length=queries.length,
                  pair_index=queries.pair_index, label=lab,
                  teacher=[teacher.describe()] * len(lab), time=np.full(len(lab), now))


@dataclass
class LoopConfig:
    """Settings of :func:`run_loop` (the options of ``oprl learn-reward``).

    acq: acquisition for the active rounds. initial: random pairs asked first. per_round:
    queries per active round. rounds: active rounds. epochs_initial / epochs_round: epochs of
    the first fit (from scratch) and of each refit. warm_start: refit from the previous round's
    model (paper) rather than from scratch. reward: the reward model's
    :class:`~oprl_cli.reward.model.RewardConfig` (kind follows ``acq``). teacher: the simulated
    teacher. acq_beta: Bradley-Terry temperature of information gain (None: ``reward.beta``).
    budget_s: anytime search budget per query round. keep_models: write every round's model.
    mc_masks: MC dropout's posterior samples when scoring pairs, ``fixed`` or ``per-pair`` (the
    paper's; :func:`oprl_cli.reward.select.search`). tie_break: how equal scores are ordered,
    ``soft``, ``random`` or ``first`` (None: ``select.DEFAULT_TIE_BREAK``).
    """

    acq: str = "ensem-dis"
    initial: int = 5
    per_round: int = 1
    rounds: int = 10
    epochs_initial: int = 5
    epochs_round: int = 1
    warm_start: bool = True
    reward: object = None  # RewardConfig
    teacher: TeacherConfig = field(default_factory=TeacherConfig)
    acq_beta: float | None = None
    budget_s: float | None = None
    seed: int = 0
    keep_models: bool = False
    mc_masks: str = "fixed"
    tie_break: str | None = None

    def validate(self) -> "LoopConfig":
        from oprl_cli.reward.select import check_mc_masks

        parse_acquisition(self.acq)
        check_mc_masks(self.mc_masks)
        if self.tie_break is not None:
            from oprl_cli.reward.select import check_tie_break

            check_tie_break(self.tie_break)
        if self.initial < 1:
            raise OprlError(f"--initial must be at least 1, got {self.initial}")
        if self.per_round < 1:
            raise OprlError(f"--per-round must be at least 1, got {self.per_round}")
        if self.rounds < 0:
            raise OprlError(f"--rounds must be >= 0, got {self.rounds}")
        if self.epochs_initial < 1 or self.epochs_round < 0:
            raise OprlError("--epochs-initial must be >= 1 and --epochs-round >= 0")
        self.teacher.validate()
        return self


def _json_safe(o):
    from oprl_cli.checks import json_safe

    return json_safe(o, nonfinite="string")


def run_loop(ds, dataset_path: str, pool, pool_path: str | Path, cfg: LoopConfig,
             out_dir: str | Path, log: Callable[[str], None] = lambda s: None) -> dict:
    """Run the active loop; write its files into ``out_dir``; return the summary dict.

    Each round is the API's stages on objects: :func:`oprl_cli.api.choose_queries`,
    :func:`oprl_cli.api.label` and :func:`oprl_cli.api.fit_reward`.
    """
    from oprl_cli import api
    from oprl_cli.reward.model import RewardConfig, save_reward_model

    cfg.validate()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    kind = model_kind_for(cfg.acq, getattr(cfg.reward, "kind", None) if cfg.reward else None)
    rcfg = dataclasses.replace(cfg.reward or RewardConfig(), kind=kind).validate()
    cmd = current_command()
    # the teacher's reward also scores held-out accuracy
    if cfg.teacher.reward == "gt":
        ds_eval = ds
    else:
        ds_eval = ds.with_rewards(teacher_rewards(ds, cfg.teacher),
                                  {"task": cfg.teacher.reward})
    heldout = pool.pair_rows(heldout=True) if len(pool.heldout) else None
    labels_path = out / "labels.h5"
    reward_path = out / "reward.h5"
    if labels_path.exists():
        labels_path.unlink()
    model = None
    rounds: list[dict] = []
    t_start = time.perf_counter()

    for r in range(cfg.rounds + 1):
        seed_r = cfg.seed + r
        t0 = time.perf_counter()
        labels = read_labels(labels_path) if labels_path.exists() else None
        # choose: round 0 has no model and no labels, so scorer_for's rule makes it random
        q_path = out / f"queries-{r:02d}.h5"
        q_inputs = [pool_path] + ([reward_path] if r > 0 else []) + \
            ([labels_path] if labels is not None else [])
        chosen = api.choose_queries(
            pool, cfg.acq, cfg.initial if r == 0 else cfg.per_round, model=model,
            pool_ref=pool_path,
            model_ref=str(reward_path), labels=labels,
            labels_ref=str(labels_path) if labels is not None else None, dataset=ds,
            seed=seed_r, budget_s=cfg.budget_s, beta=cfg.acq_beta, mc_masks=cfg.mc_masks,
            output=q_path, tie_break=cfg.tie_break,
            provenance_inputs=q_inputs, command=cmd)
        res, q = chosen.search, chosen.queries
        t_sel = time.perf_counter() - t0
        for note in res.notes:
            log(f"[yellow]note:[/] round {r}: {note}")
        # label: the simulated teacher answers; appended to labels.h5
        t1 = time.perf_counter()
        new = api.label(q, labels_path, teacher_config=cfg.teacher, seed=seed_r, dataset=ds,
                        provenance_inputs=[q_path], command=cmd).labels
        t_lab = time.perf_counter() - t1
        labels = read_labels(labels_path)
        # fit: from scratch in round 0 (or without warm starts), else warm from the last model
        t2 = time.perf_counter()
        if r == 0 or not cfg.warm_start:
            fcfg = dataclasses.replace(rcfg, epochs=cfg.epochs_initial)
            init = None
        else:
            fcfg = dataclasses.replace(rcfg, epochs=cfg.epochs_round)
            init = model
        try:
            fitted = api.fit_reward(labels, dataset=ds_eval, config=fcfg, init=init,
                                    heldout=heldout, seed=seed_r, write=False,
                                    labels_ref=str(labels_path))
        except OprlError as e:
            if r == 0 and "no usable labels" in str(e):
                raise OprlError(f"the teacher skipped all {cfg.initial} initial pairs; lower "
                                "--skip-below or raise --initial") from e
            raise
        model, metrics = fitted.model, fitted.metrics
        t_fit = time.perf_counter() - t2
        fit_prov = Provenance.make([labels_path] + ([reward_path] if init is not None else []),
                                   seed=seed_r, command=cmd)
        save_reward_model(model, reward_path, fit_prov)
        if cfg.keep_models:
            save_reward_model(model, out / f"reward-{r:02d}.h5", fit_prov)
        acc = metrics.get("heldout_accuracy", float("nan"))
        counts = labels.counts()
        row = {"round": r, "labels": len(labels), "usable_labels": len(labels) - counts["skipped"],
               "heldout_accuracy": acc, "acquisition": q.acquisition,
               "queries": {"pair_index": q.pair_index.tolist(), "score": q.score.tolist(),
                           "label": new.label.tolist()},
               "train_loss": metrics.get("final_loss"), "select_s": t_sel, "label_s": t_lab,
               "fit_s": t_fit, "scored": res.scored, "file": q_path.name,
               "search": res.summary()}
        rounds.append(row)
        log(f"round {r:2d}: {len(labels):3d} labels ({q.acquisition}, "
            f"{'+'.join(str(x) for x in new.label.tolist())})  held-out accuracy "
            f"{acc:.3f}  (select {t_sel:.2f} s, fit {t_fit:.2f} s)")

    final = rounds[-1]
    summary = {
        "dataset": str(dataset_path), "dataset_sha256": pool.dataset_sha256,
        "pool": str(pool_path), "acquisition": cfg.acq, "initial": cfg.initial,
        "per_round": cfg.per_round, "rounds": cfg.rounds, "seed": cfg.seed,
        "epochs_initial": cfg.epochs_initial, "epochs_round": cfg.epochs_round,
        "warm_start": cfg.warm_start, "teacher": cfg.teacher.describe(),
        "reward_config": rcfg.to_dict(), "acq_beta": cfg.acq_beta, "mc_masks": cfg.mc_masks,
        "tie_break": cfg.tie_break,
        "heldout_pairs": int(len(pool.heldout)),
        "final_heldout_accuracy": final["heldout_accuracy"], "labels": final["labels"],
        "reward": str(reward_path), "labels_file": str(labels_path),
        "seconds": time.perf_counter() - t_start, "command": cmd, "history": rounds,
    }
    summary = _json_safe(summary)
    with atomic_path(out / "summary.json") as tmp:  # a reader never sees half a file
        tmp.write_text(strict_dumps(summary, indent=1) + "\n")
    return summary
