"""The pieces of the active reward-learning loop (``oprl learn-reward``,
:func:`oprl_cli.api.learn_reward`): which model scores a round (:func:`scorer_for`), the queries a
search gives, a simulated teacher's labels, and the loop's settings (:class:`LoopConfig`).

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

``examples/active_loop.sh`` runs the same loop with the separate commands; the loop itself is
:func:`oprl_cli.api.run_loop` (it calls the API's stages).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from oprl_cli.checks import check_model_fits
from oprl_cli.errors import OprlError
from oprl_cli.formats.labels import Labels
from oprl_cli.formats.queries import Queries
from oprl_cli.reward.acquisition import Acquisition, get_acquisition
from oprl_cli.reward.fit import fit_reward
from oprl_cli.reward.model import RewardConfig
from oprl_cli.reward.select import (SearchResult, check_mc_masks, check_model_for, check_tie_break,
                                    parse_acquisition)
from oprl_cli.reward.teachers import TeacherConfig, teach


def acquisition_of(acq: str | Acquisition) -> Acquisition:
    """``acq`` if it is an :class:`Acquisition`, else the one registered under that name: the
    one place a name becomes an acquisition on its way down."""
    return acq if isinstance(acq, Acquisition) else get_acquisition(acq)


def model_kind_for(acq: str | Acquisition, kind: str | None = None) -> str:
    """Reward model kind an acquisition needs (``random`` takes ``kind``, default ensemble)."""
    a = acquisition_of(acq)
    need, acq = a.posterior, a.name
    if need is not None and kind is not None and kind != need:
        raise OprlError(f"--acq {acq} scores with a {need} model but --kind is {kind}; drop "
                        f"--kind or pick a {kind} acquisition")
    return need or kind or "ensemble"


def fit_for_acquisition(ds, labels, acq: str | Acquisition, seed: int, config=None,
                        labels_path=None):
    """The uncertainty model an acquisition needs, fitted from ``labels`` as ``oprl fit-reward``
    would (its defaults, with the kind the acquisition implies)."""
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


def scorer_for(acq: str | Acquisition, ds, *, model=None, model_ref: str | None = None, labels=None,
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
    ``acq``: the :class:`Acquisition` (or its name).
    """
    a = acquisition_of(acq)
    acq = a.name
    if not a.needs_model:
        return Scorer(None, acq, acq, None, None)
    if model is not None:
        check_model_fits(model, ds, model_ref)
        check_model_for(acq, model, model_ref)
        return Scorer(model, acq, acq, "given", str(model_ref) if model_ref else None)
    n = usable_labels(labels)
    if n > 0:
        where = labels_ref or "the labels"
        m, _ = fit_for_acquisition(ds, labels, a, seed, config=config, labels_path=labels_ref)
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
        parse_acquisition(self.acq)
        check_mc_masks(self.mc_masks)
        if self.tie_break is not None:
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
