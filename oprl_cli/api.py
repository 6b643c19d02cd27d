"""oprl's public Python API: one function per stage of the pipeline.

>>> import oprl_cli as oprl
>>> ds = oprl.collect("maze2d-umaze", "umaze.h5", steps=20_000).path       # a dataset file
>>> pool = oprl.pool("umaze.h5").path                                       # candidate pairs
>>> q = oprl.choose_queries(pool, "ensem-dis", 10, output="q0.h5")         # round 0: random
>>> lab = oprl.label("q0.h5", "labels.h5", task="gt").path                 # a simulated teacher
>>> rm = oprl.fit_reward(lab, "reward.h5").path                             # a reward model
>>> rel = oprl.relabel("umaze.h5", rm, "umaze.rl.h5").path                  # learned rewards
>>> pol = oprl.train_policy(rel, "awr", "policy.h5", length=50).path
>>> oprl.evaluate([pol], "eval.h5", episodes=5).report.summary
>>> oprl.degradation("umaze.h5", "awr", "deg.json", seeds=2).result.degradation_pct

Each function takes files (paths) or the objects they hold, returns a small result object
(its ``path`` is what was written, when an ``output`` was given or derived) and raises
:class:`~oprl_cli.errors.OprlError` with one line saying what is wrong and how to fix it. The
``oprl`` commands are these functions behind argument parsing and printing; ``learn-reward``
(:mod:`oprl_cli.reward.loop`) and live labelling (:mod:`oprl_cli.interactive.live`) call the
same :func:`choose_queries`, :func:`label` and :func:`fit_reward`.

Outputs. ``output=None`` with ``write=True`` (the default of the file-making stages) derives
the name beside the input as the commands do (:func:`oprl_cli.paths.derive_output`);
``write=False`` returns the objects without writing anything.

The rule for an acquisition that needs a model when none exists is
:func:`oprl_cli.reward.loop.scorer_for` (given model, else fitted from the labels, else a
random round); cross-file checks live in :mod:`oprl_cli.checks`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from oprl_cli import presets
from oprl_cli.checks import (check_labels_for_pool, check_model_fits, check_pool_dataset,
                             check_same_dataset)
from oprl_cli.collectors import COLLECTORS, collect as make
from oprl_cli.envs.task_rewards import get_task_reward
from oprl_cli.envs.tasks import maze_map_for
from oprl_cli.errors import FormatError, OprlError
from oprl_cli.formats.common import (Provenance, atomic_path, current_command, jsonable, peek_kind,
                                     strict_dumps)
from oprl_cli.formats.dataset import (dataset_sha256, open_dataset, output_format, read_dataset,
                                      write_dataset)
from oprl_cli.formats.dataset_type import evaluation_env_spec
from oprl_cli.formats.eval_report import write_eval_report
from oprl_cli.formats.labels import append_labels, read_labels, write_labels
from oprl_cli.formats.minari import minari_id_output
from oprl_cli.formats.pool import read_pool, write_pool
from oprl_cli.formats.queries import read_queries, write_queries
from oprl_cli.formats.sources import dataset_hash_path, resolve_source
from oprl_cli.lineage import has_ground_truth_rewards, labels_pool
from oprl_cli.locking import labels_lock, lock_path
from oprl_cli.paths import checkpoint_path_for, derive_output
from oprl_cli.relabelling import output_format_for, relabel as rel, relabel_file
from oprl_cli.render.compose import write_png
from oprl_cli.render.reward_map import (PATH_COLORS, Panel, Path_, RewardMap, bin_means, draw_map,
                                        map_grid, map_layout, map_states)
from oprl_cli.reward.fit import fit_reward as fit
from oprl_cli.reward.loop import (LoopConfig, acquisition_of, model_kind_for, oracle_labels,
                                  queries_from_search, scorer_for)
from oprl_cli.reward.model import RewardConfig, load_reward_model, save_reward_model
from oprl_cli.reward.pool import (PoolSpec, input_kind, labelled_pairs, load_dataset_checked,
                                  open_pool_input, pair_keys, pool_for_dataset)
from oprl_cli.reward.select import _exclude_mask, search
from oprl_cli.reward.teachers import TeacherConfig, teacher_rewards
from oprl_cli.rl import algorithm_class
from oprl_cli.rl.degradation import default_workers, run_degradation
from oprl_cli.rl.evaluate import evaluate as run, load_policy, trajectories, uniform_policy
from oprl_cli.tables import write_tables


PathLike = str | os.PathLike

__all__ = ["collect", "pool", "choose_queries", "label", "fit_reward", "learn_reward", "relabel",
           "train_policy", "evaluate", "degradation", "tables", "reward_config", "reward_map",
           "CollectResult", "PoolResult", "QueriesResult", "LabelResult", "FitResult",
           "LearnRewardResult",
           "RelabelResult", "TrainPolicyResult", "EvalResult", "DegradationRun"]


def _is_path(x) -> bool:
    return isinstance(x, (str, os.PathLike))


def _read_if_path(x, reader: Callable, ref: str | None = None):
    """``(object, its path)``: ``x`` read with ``reader`` when it is a path, else ``x`` itself
    with ``ref`` (what the caller says it came from, or None)."""
    return (reader(x), str(x)) if _is_path(x) else (x, ref)


# ---- collect --------------------------------------------------------------------------------

@dataclass
class CollectResult:
    dataset: Any  # formats.dataset.Dataset
    path: Path | None
    format: str | None
    simulate_s: float
    write_s: float


def collect(name: str, output: PathLike | None = None, *, steps: int | None = None,
            seed: int = 0, noise: float = 0.0, format: str | None = None, force: bool = False,
            write: bool = True, progress: Callable[[int, int], None] | None = None
            ) -> CollectResult:
    """Make the dataset ``name`` (:data:`oprl_cli.collectors.COLLECTORS`) and write it to
    ``output`` (default ``./NAME``, a Minari folder; ``./NAME.h5`` with ``format="hdf5"``)."""
    if name not in COLLECTORS:
        raise OprlError(f"unknown dataset name '{name}'; choose one of: "
                        f"{', '.join(COLLECTORS)}")
    if format is not None and format not in ("minari", "hdf5"):
        raise OprlError(f"--format must be minari or hdf5, got '{format}'")
    out = fmt = None
    if write:
        if output is None:
            out = Path(name + (".h5" if format == "hdf5" else ""))
        elif minari_id_output(output) is not None:  # -o NAMESPACE/NAME-vN: the Minari root
            if format == "hdf5":
                raise OprlError(f"-o {output} names a Minari dataset; drop --format hdf5 or "
                                "give a path ending in .h5")
            out = minari_id_output(output)
        else:
            out = Path(output)
        fmt = output_format(out, format)
        if out.exists() and not force:
            raise OprlError(f"{out}: already exists; pass --force to overwrite it or choose "
                            "another -o")
    t0 = time.perf_counter()
    ds = make(name, steps=steps, seed=seed, noise=noise, progress=progress)
    t_sim = time.perf_counter() - t0
    if write:
        write_dataset(ds, out, Provenance.make(inputs=[], seed=seed), fmt=fmt)
    return CollectResult(ds, out, fmt, t_sim, time.perf_counter() - t0 - t_sim)


# ---- pool -----------------------------------------------------------------------------------

@dataclass
class PoolResult:
    pool: Any  # formats.pool.Pool
    path: Path | None
    notes: list[str] = field(default_factory=list)


def pool(dataset: PathLike, output: PathLike | None = None, *, length: int | None = None,
         snippets: int | None = None, pairs: int | None = None, heldout: int | None = None,
         heldout_snippets: int | None = None, seed: int = 0, layout: str = "episodes",
         force: bool = False, write: bool = True) -> PoolResult:
    """Draw a pool of candidate snippet pairs (and held-out pairs) from a dataset file.

    ``layout``: "episodes" (oprl's) or "paper" (the paper's candidates, the same held-out
    pairs; see :mod:`oprl_cli.reward.pool`)."""
    spec = PoolSpec(seed=seed, layout=layout)
    for k, v in (("length", length), ("snippets", snippets), ("pairs", pairs),
                 ("heldout", heldout), ("heldout_snippets", heldout_snippets)):
        if v is not None:
            setattr(spec, k, v)
    spec.validate()
    src = str(dataset)
    out = derive_output(output, src, "pool", force=force) if write else None
    with open_dataset(src) as ds:  # the episode index only: no observation is read
        p = pool_for_dataset(ds, spec, src, dataset_sha256(src))
    if out is not None:
        write_pool(p, out, Provenance.make([src], seed=seed))
    return PoolResult(p, out, list(spec.notes))


# ---- choose queries -------------------------------------------------------------------------

@dataclass
class QueriesResult:
    queries: Any  # formats.queries.Queries
    path: Path | None
    search: Any  # reward.select.SearchResult
    scorer: Any  # reward.loop.Scorer: the model used and how it was obtained
    pool: Any
    pool_path: Path | None
    dataset: Any
    made_pool: bool = False
    notes: list[str] = field(default_factory=list)


def choose_queries(pool, acq: str = "ensem-dis", n: int = 1, *, model=None, labels=None,
                   output: PathLike | None = None, seed: int = 0,
                   budget_s: float | None = None, beta: float | None = None,
                   mc_masks: str = "fixed",
                   exclude=None, dataset=None, write: bool = True, force: bool = False,
                   model_ref: str | None = None, labels_ref: str | None = None,
                   pool_ref: PathLike | None = None, reward_config=None, provenance_inputs: list | None = None,
                   command: list | None = None, tie_break: str | None = None) -> QueriesResult:
    """Choose the ``n`` most informative unlabelled pairs of ``pool`` with acquisition ``acq``.

    ``pool``: a pool file, a dataset file (its default pool is made or reused beside it) or a
    :class:`~oprl_cli.formats.pool.Pool` (then ``dataset`` is its Dataset and ``pool_ref`` the
    path the queries record). ``model``: a
    reward-model file or :class:`~oprl_cli.reward.model.RewardModel`; ``labels``: a labels file
    or :class:`~oprl_cli.formats.labels.Labels` (their pairs are never asked again). Which model
    scores is :func:`oprl_cli.reward.loop.scorer_for`'s rule. ``exclude``: more pair indices (or
    a boolean mask) not to ask. ``mc_masks``: MC dropout's samples when scoring, ``fixed`` or
    ``per-pair`` (the paper's; see :func:`oprl_cli.reward.select.search`). ``tie_break``:
    ``soft``, ``random`` or ``first`` (None: ``select.DEFAULT_TIE_BREAK``). Writes the
    queries to ``output`` (derived beside the pool when None) unless ``write=False``.
    """
    a = acquisition_of(acq)  # looked up once; the object goes down
    kind = a.posterior
    if n < 1:
        raise OprlError(f"-n must be at least 1, got {n}")
    if budget_s is not None and budget_s <= 0:
        raise OprlError(f"--budget-s must be positive, got {budget_s}")
    made, notes = False, []
    if _is_path(pool):
        src = str(pool)
        out = derive_output(output, src, "queries", force=force) if write else None
        the_pool, pool_path, ds, _, made = open_pool_input(src)
        pool_path = Path(pool_path)
        if made:
            notes.append(f"made the default pool {pool_path} ({the_pool.num_pairs} candidate "
                         "pairs)")
        elif str(pool_path) != src:
            notes.append(f"using the default pool {pool_path}")
    else:
        if dataset is None:
            raise OprlError("choose_queries: a Pool object needs its dataset (dataset=...)")
        the_pool, ds = pool, dataset
        ref = pool_ref or getattr(pool, "source", "") or None
        pool_path = Path(ref) if ref else None
        out = Path(output) if (write and output is not None) else None
    lab = labels
    if _is_path(labels):
        labels_ref = labels_ref or str(labels)
        lab = read_labels(labels)
    if lab is not None:
        check_labels_for_pool(the_pool, lab, labels_ref)
    ex = labelled_pairs(the_pool, lab)
    if exclude is not None:
        ex = ex | _exclude_mask(exclude, the_pool.num_pairs)
    if kind is not None and model is None and lab is not None and len(lab) == 0 and \
            labels_ref is not None:
        raise FormatError(labels_ref, "holds no labels",
                          "label some pairs first, or omit --labels for a random round")
    scorer_model = model
    if _is_path(model):
        model_ref = model_ref or str(model)
        scorer_model = None
        if kind is not None:
            scorer_model = load_reward_model(model)
    sc = scorer_for(a, ds, model=scorer_model, model_ref=model_ref, labels=lab,
                    labels_ref=labels_ref, seed=seed, config=reward_config)
    res = search(sc.model, ds, the_pool, sc.used, n, ex, seed,
                 budget_s if sc.model is not None else None, beta, mc_masks=mc_masks,
                 **({} if tie_break is None else {"tie_break": tie_break}))
    q = queries_from_search(res, the_pool, pool_path, sc.description, a.name, labels_ref)
    if out is not None:
        inputs = provenance_inputs
        if inputs is None:
            inputs = [pool_path] + ([model] if _is_path(model) and kind is not None else []) + \
                ([labels] if _is_path(labels) else [])
        write_queries(q, out, Provenance.make([i for i in inputs if i is not None], seed=seed,
                                              command=command))
    return QueriesResult(q, out, res, sc, the_pool, pool_path, ds, made, notes)


# ---- label ----------------------------------------------------------------------------------

@dataclass
class LabelResult:
    labels: Any  # the new answers (formats.labels.Labels)
    path: Path | None
    total: int  # labels in the file after appending
    already: int  # queries found in the file already (not asked again)
    teacher: Any  # reward.teachers.TeacherConfig


def teacher(task: str = "gt", beta: float = float("inf"), gamma: float = 1.0,
            mistake: float = 0.0, skip_below: float | None = None,
            equal_within: float | None = None):
    """A simulated teacher (:class:`~oprl_cli.reward.teachers.TeacherConfig`), validated; its
    ``task`` is ``gt`` or a task reward of :data:`oprl_cli.envs.task_rewards.TASK_REGISTRY`."""
    if task != "gt":
        get_task_reward(task)  # one-line error listing the names when unknown
    return TeacherConfig(reward=task, beta=beta, gamma=gamma, mistake=mistake,
                         skip_below=skip_below, equal_within=equal_within).validate()


def label(queries, output: PathLike | None = None, *, teacher_config=None, task: str = "gt",
          beta: float = float("inf"), gamma: float = 1.0, mistake: float = 0.0,
          skip_below: float | None = None, equal_within: float | None = None, seed: int = 0,
          dataset=None, force: bool = False, write: bool = True,
          provenance_inputs: list | None = None, command: list | None = None) -> LabelResult:
    """A simulated teacher answers ``queries`` (a file or :class:`Queries`); the answers are
    appended to ``output`` (created when missing; with ``force`` replaced; default beside the
    queries). Pairs the file holds already are not asked again. ``dataset``: the Dataset
    (default: found through the queries' reference, SHA-256 checked)."""
    t = teacher_config or teacher(task, beta, gamma, mistake, skip_below, equal_within)
    q, src = _read_if_path(queries, read_queries)
    out = None
    if write:
        if output is not None and Path(output).exists() and not force:
            out = Path(output)  # append
        else:
            if output is None and src is None:
                raise OprlError("label: give output= for Queries objects")
            out = derive_output(output, src, "labels", force=force)
    if out is None:
        return _label(q, None, None, t, seed, dataset, src, provenance_inputs, command)
    with labels_lock(out):  # one session at a time; --force replaces the file under the lock
        return _label(q, out, read_labels(out) if out.exists() and not force else None, t, seed,
                      dataset, src, provenance_inputs, command, replace=force)


def _label(q, out, old, t, seed, dataset, src, provenance_inputs, command,
           replace: bool = False) -> LabelResult:
    if old is not None:
        check_same_dataset(old.dataset_sha256, q.dataset_sha256, out,
                           f"holds labels for another dataset ({old.dataset}) than the "
                           f"queries' ({q.dataset})", "write to a new labels file with -o")
    todo, already = q, 0
    if old is not None and len(old):
        seen = np.isin(pair_keys(q.start_a, q.start_b), pair_keys(old.start_a, old.start_b))
        already = int(seen.sum())
        if seen.any():
            todo = dataclasses.replace(q, **{k: getattr(q, k)[~seen] for k in
                                             ("pair_index", "start_a", "start_b", "length",
                                              "score")})
    ds = dataset
    if ds is None:
        ds, _ = load_dataset_checked(q.dataset, q.dataset_sha256, near=src)
    new = oracle_labels(ds, todo, t, seed)
    total = (len(old) if old is not None else 0) + len(new)
    if out is not None:
        inputs = provenance_inputs if provenance_inputs is not None else \
            ([src] if src is not None else [])
        prov = Provenance.make(inputs, seed=seed, command=command)
        if replace:  # atomic: temporary file + rename over the old one
            write_labels(new, out, prov)
        else:
            append_labels(out, new, prov)
    return LabelResult(new, out, total, already, t)


# ---- fit reward -----------------------------------------------------------------------------

def reward_config(init=None, *, kind: str | None = None, members: int | None = None,
                  hidden: Sequence[int] | None = None, use_actions: bool | None = None,
                  dropout: float | None = None, mc_samples: int | None = None,
                  lr: float | None = None, epochs: int | None = None,
                  batch_size: int | None = None, bootstrap: bool | None = None,
                  normalize: bool | None = None, init_ref: str | None = None):
    """A :class:`~oprl_cli.reward.model.RewardConfig` from options, defaults and a warm start.

    With ``init`` (a RewardModel) its architecture is kept: an option that contradicts it is an
    error; ``epochs`` defaults to 1 when warm-starting, else 5. ``normalize``: standardised
    inputs (default) or raw ones (the paper's); a warm start keeps the model's.
    """
    if init is not None:
        where = init_ref or "the --init model"
        given = {"hidden": tuple(hidden) if hidden else None, "use_actions": use_actions,
                 "dropout": dropout, "normalize": normalize}
        if kind is not None and kind != init.config.kind:
            raise OprlError(f"--kind {kind} contradicts --init {where} (a "
                            f"{init.config.kind} model); drop --kind or --init")
        if members is not None and init.config.kind == "ensemble" and \
                members != init.config.members:
            raise OprlError(f"--members {members} contradicts --init {where} "
                            f"({init.config.members} members); drop one of them")
        for k in ("hidden", "use_actions", "dropout", "normalize"):
            v = given[k]
            if v is not None and v != getattr(init.config, k):
                raise OprlError(f"--{k.replace('_', '-')} {v} contradicts --init {where} "
                                f"({k} {getattr(init.config, k)}); drop one of them")
        base = init.config
    else:
        base = RewardConfig()
    d = RewardConfig()
    return RewardConfig(
        kind=kind or base.kind,
        members=members if members is not None else base.members,
        hidden=tuple(hidden) if hidden else base.hidden,
        use_actions=use_actions if use_actions is not None else base.use_actions,
        dropout=dropout if dropout is not None else base.dropout,
        mc_samples=mc_samples if mc_samples is not None else base.mc_samples,
        lr=lr if lr is not None else d.lr,
        epochs=epochs if epochs is not None else (1 if init is not None else 5),
        batch_size=batch_size if batch_size is not None else d.batch_size,
        beta=base.beta, bootstrap=bool(bootstrap) if bootstrap is not None else d.bootstrap,
        normalize=normalize if normalize is not None and init is None else base.normalize,
    ).validate()


@dataclass
class FitResult:
    model: Any  # reward.model.RewardModel
    metrics: dict
    path: Path | None
    dataset_path: str | None
    config: Any
    heldout_pool: str | None = None  # the pool whose held-out pairs were scored
    heldout_pool_via: str | None = None  # "--pool", or how it was found through provenance


def fit_reward(labels, output: PathLike | None = None, *, dataset=None, config=None,
               init=None, pool=None, heldout=None, seed: int = 0, force: bool = False,
               write: bool = True, on_epoch=None, labels_ref: str | None = None,
               init_ref: str | None = None, find_pool: bool = True,
               provenance_inputs: list | None = None, command: list | None = None,
               **options) -> FitResult:
    """Fit a Bradley-Terry reward model to ``labels`` (a file or Labels).

    ``dataset``: a file or Dataset (default: the labels' dataset, found by reference and
    SHA-256-checked). ``config``: a RewardConfig, or the ``options`` of :func:`reward_config`
    (kind, members, hidden, ...). ``init``: a model file or RewardModel to warm-start from.
    ``pool`` (a file or Pool) or ``heldout`` (rows ``(start_a, start_b, length)``): held-out
    pairs to report accuracy on, against the dataset's rewards; with neither (and
    ``find_pool``), labels given as a file find their pool through their provenance, used when
    the dataset's rewards are its ground truth. The metrics are stored in the model file.
    """
    lab, labels_ref = _read_if_path(labels, read_labels, labels_ref)
    where = labels_ref or "labels"
    if len(lab) == 0 or (lab.label == -1).all():
        raise OprlError(f"{where}: holds no usable labels ({len(lab)} answers, "
                        f"{int((lab.label == -1).sum())} skipped); label some pairs first "
                        "(oprl label)")
    out = derive_output(output, labels_ref, "reward", force=force) if write else None
    ds_path = None
    if dataset is None:
        ds, ds_path = load_dataset_checked(lab.dataset, lab.dataset_sha256, near=labels_ref)
    elif _is_path(dataset):
        ds_path = str(dataset)
        ds = read_dataset(ds_path)
        if lab.dataset_sha256:
            check_same_dataset(lab.dataset_sha256, dataset_sha256(ds_path), None,
                               f"{where}: labels are for another dataset ({lab.dataset}, "
                               f"SHA-256 {lab.dataset_sha256[:12]}...), not {ds_path}",
                               "pass the dataset the labels were given on")
    else:
        ds = dataset
    init_model, init_ref = _read_if_path(init, load_reward_model, init_ref)
    cfg = config
    if cfg is None:
        cfg = reward_config(init_model, init_ref=init_ref, **options)
    elif options:
        raise OprlError("fit_reward: pass either config or its options, not both")
    if init_model is not None:
        check_model_fits(init_model, ds, init_ref, f"dataset {ds_path or 'given'}",
                         "warm-start from a model of this dataset")
    pool_ref, pool_via = None, None
    if pool is None and heldout is None and find_pool and labels_ref:
        # the labels' own pool, found through their provenance (when the rewards are the GT)
        found, why = labels_pool(lab, labels_ref)
        if found and has_ground_truth_rewards(ds) and _has_heldout(found):
            pool, pool_via = found, why
    elif pool is not None:
        pool_via = "--pool"
    if pool is not None:
        p, pool_ref = _read_if_path(pool, read_pool)
        check_same_dataset(p.dataset_sha256, lab.dataset_sha256, None,
                           f"{pool_ref or 'pool'}: pool is for another dataset ({p.dataset}) "
                           f"than the labels ({lab.dataset})", "pass the labels' pool")
        check_pool_dataset(p, ds, pool_ref)
        if p.heldout.shape[0] == 0:
            raise OprlError(f"{pool_ref or 'pool'}: pool has no held-out pairs; re-create it "
                            "with held-out pairs or drop --pool")
        heldout = p.pair_rows(heldout=True)
    model, metrics = fit(ds, lab, cfg, seed=seed, init=init_model, heldout=heldout,
                         labels_path=labels_ref, on_epoch=on_epoch)
    if out is not None:
        inputs = provenance_inputs
        if inputs is None:
            inputs = [labels_ref] + ([str(dataset_hash_path(ds_path))] if ds_path else []) + \
                ([init_ref] if init_ref else []) + ([pool_ref] if pool_ref else [])
        prov = Provenance.make(inputs=[i for i in inputs if i], seed=seed, command=command)
        extra = {"dataset": str(ds_path), "dataset_sha256": lab.dataset_sha256,
                 "labels": str(labels_ref)} if ds_path else None
        if pool_ref is not None:
            metrics.update(heldout_pool=pool_ref, heldout_pool_via=pool_via)
        save_reward_model(model, out, prov, metrics=metrics,
                          **({"extra": extra} if extra else {}))
    return FitResult(model, metrics, out, None if ds_path is None else str(ds_path), cfg,
                     pool_ref, pool_via)


def _has_heldout(pool_path: str) -> bool:
    try:
        return read_pool(pool_path).heldout.shape[0] > 0
    except OprlError:
        return False


# ---- relabel --------------------------------------------------------------------------------

@dataclass
class RelabelResult:
    dataset: Any  # the relabelled Dataset (write=False), else what was written (.meta, len)
    path: Path | None


def relabel(dataset: PathLike, reward: PathLike, output: PathLike | None = None, *,
            normalize: str = "none", seed: int = 0, force: bool = False, write: bool = True,
            progress: Callable[[int, int], None] | None = None) -> RelabelResult:
    """Replace a dataset's rewards with ``reward``: a reward-model file, ``zero``, ``avg``,
    ``random``, ``gt`` (see :mod:`oprl_cli.relabelling`). The output keeps the input's format (an
    ``output`` ending in .h5 writes oprl HDF5; a Minari id writes into the local Minari root);
    the dataset is read chunk by chunk. ``write=False`` returns the relabelled Dataset (read
    whole) without writing."""
    src = str(dataset)
    if not write:
        return RelabelResult(rel(read_dataset(src), str(reward), normalize=normalize,
                                 seed=seed, progress=progress), None)
    with open_dataset(src) as ds:  # the episode index: the data is read chunk by chunk
        fmt = "minari" if minari_id_output(output) else output_format_for(ds, output)
    out = derive_output(minari_id_output(output) or output, src, "relabeled",
                        ".h5" if fmt == "hdf5" else "", force)
    path, new = relabel_file(src, str(reward), out, normalize=normalize, seed=seed,
                             progress=progress, fmt=fmt)
    return RelabelResult(new, path)


# ---- learn reward: the active loop ------------------------------------------------------------

@dataclass
class LearnRewardResult:
    summary: dict  # what summary.json holds
    path: Path  # the final reward model (reward.h5)
    folder: Path  # where every file of the run is
    pool: Any  # formats.pool.Pool
    notes: list[str] = field(default_factory=list)


def learn_reward(dataset: PathLike, output: PathLike | None = None, *, config=None,
                 length: int | None = None, snippets: int | None = None,
                 pairs: int | None = None, heldout: int | None = None, force: bool = False,
                 log: Callable[[str], None] = lambda s: None,
                 on_round: Callable[[dict], None] | None = None) -> LearnRewardResult:
    """The active reward-learning loop in one process (``oprl learn-reward``).

    ``dataset``: a dataset, or a pool (then its dataset is found and checked). ``config``: a
    :class:`~oprl_cli.reward.loop.LoopConfig` (default its defaults). ``length``, ``snippets``,
    ``pairs``, ``heldout``: the pool's, when one is made (as ``oprl pool`` would, seed
    ``config.seed``; written as ``pool.h5``). ``output``: the folder for every file (default
    beside the input, ``<stem>.learn-<acq>``); with ``force`` its old contents are removed. The
    folder's labels file is locked (:func:`oprl_cli.locking.labels_lock`) for the whole run,
    before anything in the folder is removed, so that no labelling session writing to it loses
    its answers and no answer reaches it during the run. ``on_round(row)`` is called after
    every round with its row of the summary's ``history``.
    """
    cfg = (config or LoopConfig()).validate()
    src = str(dataset)
    out = derive_output(output, src, f"learn-{cfg.acq}", ext="", force=force)
    if out.exists() and not out.is_dir():
        raise OprlError(f"{out}: exists and is not a folder; pass another -o")
    out.mkdir(parents=True, exist_ok=True)
    with labels_lock(out / "labels.h5"):
        if force:
            keep = lock_path(out / "labels.h5")
            for p in out.iterdir():
                if p != keep:
                    shutil.rmtree(p) if p.is_dir() else p.unlink()
        notes: list[str] = []
        if input_kind(src) == "pool":
            the_pool = read_pool(src)
            ds, ds_path = load_dataset_checked(the_pool.dataset, the_pool.dataset_sha256,
                                               near=src)
            check_pool_dataset(the_pool, ds, src)
            pool_path = Path(src)
        else:
            ds_path, ds = src, read_dataset(src)
            spec = PoolSpec(seed=cfg.seed)
            for k, v in (("length", length), ("snippets", snippets), ("pairs", pairs),
                         ("heldout", heldout)):
                if v is not None:
                    setattr(spec, k, v)
            the_pool = pool_for_dataset(ds, spec, src, dataset_sha256(src))
            notes = list(spec.notes)
            for note in notes:
                log(f"[yellow]note:[/] {note}")
            pool_path = out / "pool.h5"
            write_pool(the_pool, pool_path, Provenance.make([src], seed=cfg.seed))
        log(f"learn-reward: {cfg.acq}, {cfg.initial} initial + {cfg.rounds} x {cfg.per_round} "
            f"queries of {the_pool.snippet_length} steps from {the_pool.num_pairs} candidate "
            f"pairs; teacher {cfg.teacher.describe()}; {len(the_pool.heldout)} held-out pairs")
        summary = _run_rounds(ds, ds_path, the_pool, pool_path, cfg, out, log, on_round)
    return LearnRewardResult(summary, Path(summary["reward"]), out, the_pool, notes)


def run_loop(ds, dataset_path: str, pool, pool_path: str | Path, cfg,
             out_dir: str | Path, log: Callable[[str], None] = lambda s: None) -> dict:
    """The loop of :func:`learn_reward` on a Dataset and Pool already at hand (benchmarks use
    it): writes its files into ``out_dir`` with its labels file locked; returns the summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with labels_lock(out / "labels.h5"):
        return _run_rounds(ds, dataset_path, pool, pool_path, cfg.validate(), out, log)


def _run_rounds(ds, dataset_path, pool, pool_path, cfg, out: Path, log,
                on_round=None) -> dict:
    """The rounds (the caller holds the labels file's lock): each round is this module's
    stages on objects -- :func:`choose_queries`, the teacher's answers appended as
    :func:`label` appends them, :func:`fit_reward`."""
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
        model, row = _one_round(r, ds, ds_eval, pool, pool_path, cfg, rcfg, model, heldout,
                                labels_path, reward_path, out, cmd, log)
        rounds.append(row)
        if on_round is not None:
            on_round(row)
    return _write_summary(ds, dataset_path, pool, pool_path, cfg, rcfg, rounds, labels_path,
                          reward_path, out, cmd, time.perf_counter() - t_start)


def _one_round(r, ds, ds_eval, pool, pool_path, cfg, rcfg, model, heldout, labels_path,
               reward_path, out, cmd, log):
    """Round ``r``: choose, label, refit; returns the new model and the round's summary row."""
    seed_r = cfg.seed + r
    t0 = time.perf_counter()
    labels = read_labels(labels_path) if labels_path.exists() else None
    # choose: round 0 has no model and no labels, so scorer_for's rule makes it random
    q_path = out / f"queries-{r:02d}.h5"
    q_inputs = [pool_path] + ([reward_path] if r > 0 else []) + \
        ([labels_path] if labels is not None else [])
    chosen = choose_queries(
        pool, cfg.acq, cfg.initial if r == 0 else cfg.per_round, model=model,
        pool_ref=pool_path, model_ref=str(reward_path), labels=labels,
        labels_ref=str(labels_path) if labels is not None else None, dataset=ds,
        seed=seed_r, budget_s=cfg.budget_s, beta=cfg.acq_beta, mc_masks=cfg.mc_masks,
        output=q_path, tie_break=cfg.tie_break, provenance_inputs=q_inputs, command=cmd)
    res, q = chosen.search, chosen.queries
    t_sel = time.perf_counter() - t0
    for note in res.notes:
        log(f"[yellow]note:[/] round {r}: {note}")
    # label: the simulated teacher answers; appended to labels.h5 (whose lock is held)
    t1 = time.perf_counter()
    new = _label(q, labels_path, labels, cfg.teacher, seed_r, ds, None, [q_path], cmd).labels
    t_lab = time.perf_counter() - t1
    labels = read_labels(labels_path)
    # fit: from scratch in round 0 (or without warm starts), else warm from the last model
    t2 = time.perf_counter()
    warm = r > 0 and cfg.warm_start
    fcfg = dataclasses.replace(rcfg, epochs=cfg.epochs_round if warm else cfg.epochs_initial)
    init = model if warm else None
    try:
        fitted = fit_reward(labels, dataset=ds_eval, config=fcfg, init=init, heldout=heldout,
                            seed=seed_r, write=False, labels_ref=str(labels_path))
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
    log(f"round {r:2d}: {len(labels):3d} labels ({q.acquisition}, "
        f"{'+'.join(str(x) for x in new.label.tolist())})  held-out accuracy "
        f"{acc:.3f}  (select {t_sel:.2f} s, fit {t_fit:.2f} s)")
    return model, row


def _write_summary(ds, dataset_path, pool, pool_path, cfg, rcfg, rounds, labels_path,
                   reward_path, out, cmd, seconds) -> dict:
    final = rounds[-1]
    summary = {
        "dataset": str(dataset_path), "dataset_sha256": pool.dataset_sha256,
        "pool": str(pool_path), "acquisition": cfg.acq, "initial": cfg.initial,
        "per_round": cfg.per_round, "rounds": cfg.rounds, "seed": cfg.seed,
        "epochs_initial": cfg.epochs_initial, "epochs_round": cfg.epochs_round,
        "warm_start": cfg.warm_start, "teacher": cfg.teacher.describe(),
        "reward_config": rcfg.to_dict(), "acq_beta": cfg.acq_beta, "mc_masks": cfg.mc_masks,
        "tie_break": cfg.tie_break, "heldout_pairs": int(len(pool.heldout)),
        "final_heldout_accuracy": final["heldout_accuracy"], "labels": final["labels"],
        "reward": str(reward_path), "labels_file": str(labels_path),
        "seconds": seconds, "command": cmd, "history": rounds,
    }
    summary = jsonable(summary, nonfinite="string")
    with atomic_path(out / "summary.json") as tmp:  # a reader never sees half a file
        tmp.write_text(strict_dumps(summary, indent=1) + "\n")
    return summary


# ---- train policy ---------------------------------------------------------------------------

@dataclass
class TrainPolicyResult:
    result: Any  # rl.train.TrainResult
    path: Path | None
    algorithm: type
    resumed: bool = False


def algorithm_config(algo: str, overrides: dict | None = None, *,
                     hidden: Sequence[int] | None = None, batch_size: int | None = None):
    """The config dataclass of algorithm ``algo`` with ``overrides`` (``--set``), ``hidden``
    (the config's ``hidden``, else ``actor_hidden`` and ``critic_hidden``) and
    ``batch_size``."""
    # lazy: rl.train imports torch (about a second); `import oprl_cli; oprl.choose_queries`
    # and every stage but training stay free of it
    from oprl_cli.rl.train import make_config

    cls = algorithm_class(algo)
    ov = dict(overrides or {})
    if hidden is not None:
        names = [f.name for f in fields(cls.config_class)]
        targets = ["hidden"] if "hidden" in names else \
            [n for n in ("actor_hidden", "critic_hidden") if n in names]
        ov.update({k: list(hidden) for k in targets if k not in ov})
    if batch_size is not None:
        ov["batch_size"] = batch_size
    return make_config(cls, ov)


def preset_training(preset: str | None, algo: str, dataset: PathLike,
                    overrides: dict | None = None,
                    length: int | None = None) -> tuple[dict, int | None]:
    """``(config overrides, length)`` for training ``algo`` on ``dataset`` under ``preset``
    (:mod:`oprl_cli.presets`): the preset's fields for the dataset's task under the user's
    ``overrides`` (which win), and the preset's length where ``length`` is None."""
    if not preset:
        return dict(overrides or {}), length
    presets.get(preset)  # an unknown name fails before the dataset is opened
    with open_dataset(dataset) as rd:
        meta = dict(rd.meta)
    cfg, n = presets.training(preset, algo, meta)
    return {**cfg, **(overrides or {})}, (length if length is not None else n)


def _check_length(cls, length: int | None) -> None:
    """A training length, in the algorithm's units, is positive (the one check of it)."""
    if length is not None and length <= 0:
        raise OprlError(f"--{cls.unit}s must be positive, got {length}")


def train_policy(dataset: PathLike, algo: str = "awr", output: PathLike | None = None, *,
                 length: int | None = None, config=None, seed: int = 0,
                 threads: int | None = None, checkpoint_every: int | None = None,
                 restart: bool = False, keep_checkpoint: bool = False, force: bool = False,
                 progress=None) -> TrainPolicyResult:
    """Train algorithm ``algo`` (its class, or a registered name: looked up here, once, and
    the class handed down) offline on a dataset file's rewards; write the policy file.

    ``length``: training units (the algorithm's ``unit``; default its ``default_length``).
    ``config``: its config dataclass or a dict of overrides. A checkpoint beside the output
    (``NAME.ckpt.h5``) is resumed from unless ``restart``; removed after a finished run unless
    ``keep_checkpoint``. ``progress(done, total, metrics)`` is called now and then.
    """
    # lazy: rl.train imports torch (about a second); `import oprl_cli; oprl.choose_queries`
    # and every stage but training stay free of it
    from oprl_cli.rl.train import make_config, save_policy, train
    cls = algorithm_class(algo)
    _check_length(cls, length)
    src = str(dataset)
    ds = read_dataset(src)
    if config is None or isinstance(config, dict):
        config = make_config(cls, config)
    out = derive_output(output, src, "policy", ".h5", force)
    ckpt = checkpoint_path_for(out)
    if restart and ckpt.exists():
        ckpt.unlink()
    resumed = ckpt.exists()
    res = train(ds, cls, config=config, total=cls.default_length if length is None else length,
                seed=seed, threads=threads, checkpoint=ckpt, checkpoint_every=checkpoint_every,
                resume=True, dataset_ref=src, dataset_sha256=dataset_sha256(src),
                progress=progress)
    path = save_policy(res, out, Provenance.make(inputs=[dataset_hash_path(src)], seed=seed))
    if ckpt.exists() and not keep_checkpoint:
        ckpt.unlink()
    return TrainPolicyResult(res, Path(path), cls, resumed)


# ---- evaluate -------------------------------------------------------------------------------

@dataclass
class EvalResult:
    report: Any  # formats.eval_report.EvalReport
    path: Path | None


def uniform_random_target(path: PathLike):
    """The uniform-random policy in the env of a policy file or a dataset."""
    path = str(path)
    fmt, p = resolve_source(path)
    if fmt == "hdf5" and peek_kind(p) == "policy":
        t = load_policy(path)
        return uniform_policy(t.env_spec, t.meta)
    ds = read_dataset(path)
    u = uniform_policy(evaluation_env_spec(ds.meta), ds.meta)
    u.info["dataset"] = path
    return u


def evaluate(policies: Sequence[PathLike] | PathLike, output: PathLike | None = None, *,
             episodes: int = 10, seeds: Sequence[int] = (0,), env: str | None = None,
             task: str | None = None, max_steps: int | None = None,
             random_return=None, gt_return=None, uniform_random: bool = False,
             force: bool = False, write: bool = True,
             progress: Callable[[int], None] | None = None) -> EvalResult:
    """Roll policy files out (deterministic actions) and write an eval report.

    ``task``: a task reward (:data:`oprl_cli.envs.task_rewards.TASK_REGISTRY`) to sum instead of
    the dataset's ground truth; ``env``: a gymnasium id to evaluate in instead of the recorded
    evaluation env; ``uniform_random``: evaluate a seeded uniform random policy in the env of
    the one policy or dataset given. ``random_return`` / ``gt_return``: the paper's score 0 /
    100 (numbers or eval-report files).
    """
    paths = [str(policies)] if _is_path(policies) else [str(p) for p in policies]
    if not paths:
        raise OprlError("no policy given")
    seeds = list(seeds)
    if uniform_random:
        if len(paths) != 1:
            raise OprlError("--uniform-random takes one policy or dataset (naming the env)")
        targets = [uniform_random_target(paths[0])]
    else:
        targets = [load_policy(p) for p in paths]
    out = derive_output(output, paths[0], "eval", ".h5", force) if write else None
    rep = run(targets, episodes=episodes, seeds=seeds, env_id=env, task=task,
              max_steps=max_steps, random_return=random_return, gt_return=gt_return,
              progress=progress)
    path = None
    if out is not None:
        inputs = [p for p in paths if Path(p).is_file()]
        for ref in (random_return, gt_return):
            if ref is not None and Path(str(ref)).is_file():
                inputs.append(str(ref))
        path = write_eval_report(rep, out, Provenance.make(inputs=inputs, seed=seeds[0]))
    return EvalResult(rep, None if path is None else Path(path))


# ---- reward map -----------------------------------------------------------------------------

@dataclass
class RewardMapResult:
    map: Any  # render.reward_map.RewardMap
    path: Path | None

    @property
    def image(self):
        return self.map.image


def reward_map(dataset: PathLike, output: PathLike | None = None, *, model=None,
               task: str | None = None, policies: Sequence[PathLike] = (), episodes: int = 1,
               max_steps: int | None = None, seed: int = 0, velocity: str = "data",
               samples: int = 16, bins_per_cell: int = 8, size: int = 320,
               force: bool = False, write: bool = True) -> RewardMapResult:
    """A PNG of a maze dataset's plane: the learned reward ``model`` (a reward-model file or
    :class:`~oprl_cli.reward.model.RewardModel`) as a heatmap beside the true ``task`` reward
    (default: the dataset's ``gt_reward``; ``task="none"`` draws no true panel), walls drawn,
    and ``episodes`` rollouts of each policy file drawn on both panels (episode ``i`` is
    episode ``i`` of ``oprl eval --seeds SEED``). Velocity convention and colours:
    :mod:`oprl_cli.render.reward_map`. Writes ``output`` (default beside the dataset,
    ``<stem>.reward-map.png``) unless ``write=False``."""
    src = str(dataset)
    if model is None and task == "none":
        raise OprlError("nothing to draw: give a reward model (--model) or a task (--task)")
    if episodes <= 0:
        raise OprlError(f"--episodes must be positive, got {episodes}")
    out = derive_output(output, src, "reward-map", ".png", force) if write else None
    ds = read_dataset(src)
    layout = maze_map_for(ds.meta)
    if layout is None:
        raise OprlError(f"{src}: is not a maze dataset (no maze_map in its metadata and no known "
                        "maze in its name); reward maps are drawn for maze2d / PointMaze data")
    grid = map_grid(layout, bins_per_cell, float(ds.meta.get("maze_size_scaling", 1.0) or 1.0))
    map_layout(grid, 1, size)  # validates size before any work
    st = map_states(grid, ds.observations, ds.actions, velocity, samples, seed)
    panels = []
    if model is not None:
        m, ref = _read_if_path(model, load_reward_model, getattr(model, "source", None))
        check_model_fits(m, ds, ref, f"dataset {src}")
        acts = st.actions if m.config.use_actions else None
        r = m.mean_rewards(st.observations, acts)
        name = Path(ref).name if ref else "model"
        panels.append(Panel(f"learned reward ({name})", bin_means(grid, r, st.bins)))
    task_name = task or (ds.meta.get("gt_reward") if ds.meta.get("gt_reward") not in
                         (None, "env", "environment") else None)
    if task_name and task_name != "none":
        tr = get_task_reward(task_name)
        o = st.observations
        a = st.actions if st.actions is not None else np.zeros((len(o), 0), np.float32)
        r = np.asarray(tr(o, a, o, ds.meta), np.float64)
        panels.append(Panel(f"true reward: {task_name}", bin_means(grid, r, st.bins)))
    if not panels:
        raise OprlError(f"{src}: records no gt_reward to draw; pass --task NAME or --model")
    paths, rollouts = [], []
    if policies:
        for k, pol in enumerate(policies):
            t = load_policy(pol)
            if t.obs_dim != ds.obs_dim:
                raise OprlError(f"{pol}: policy takes {t.obs_dim}-dimensional observations, "
                                f"the dataset {src} has {ds.obs_dim}; pass a policy of this maze")
            res = trajectories(t, episodes=episodes, seed=seed, max_steps=max_steps,
                               task=task_name if task_name and task_name != "none" else None)
            label = Path(str(pol)).name
            for i, xs in enumerate(res["states"]):
                paths.append(Path_(np.asarray(xs)[:, :2], label, PATH_COLORS[k % len(PATH_COLORS)]))
                row = {"policy": str(pol), "episode": i, "steps": int(res["lengths"][i]),
                       "return": float(res["returns"][i]), "reward": res["reward"],
                       "start": [float(v) for v in xs[0, :2]],
                       "end": [float(v) for v in xs[-1, :2]]}
                if res["success"] is not None:
                    row["success"] = bool(res["success"][i])
                row.update({n: float(v[i]) for n, v in res["metrics"].items()})
                rollouts.append(row)
    goal = ds.meta.get("goal")
    img = draw_map(grid, panels, paths, goal=goal, size=size)
    rm = RewardMap(img, grid, panels, velocity, len(st.observations), st.empty, rollouts)
    if out is not None:
        write_png(img, out)
    return RewardMapResult(rm, out)


# ---- degradation ----------------------------------------------------------------------------

@dataclass
class DegradationRun:
    result: Any  # rl.degradation.DegradationResult
    path: Path | None
    work_dir: Path
    workers: int
    data: dict  # what the JSON results file holds


def degradation(dataset: PathLike, algo: str = "awr", output: PathLike | None = None, *,
                seeds: int = 3, workers: int | None = None, config: dict | None = None,
                length: int | None = None, eval_episodes: int = 10,
                max_steps: int | None = None, work_dir: PathLike | None = None,
                force: bool = False, progress=None, executor=None,
                batch_runs: int = 0, pct_denominator: str = "range") -> DegradationRun:
    """The paper's GT / Avg / Zero / Random experiment on a dataset file (see
    :mod:`oprl_cli.rl.degradation`); writes the JSON results file.

    ``batch_runs`` (AWR): trainings per batched model, 0 = all of a worker's jobs, 1 = one
    training per job. ``workers`` None: one for batched AWR, else one per CPU core."""
    _check_length(algorithm_class(algo), length)
    if workers is None:
        workers = default_workers(algo, batch_runs)
    src = str(dataset)
    out = derive_output(output, src, "degradation", ".json", force)
    wd = Path(work_dir) if work_dir is not None else \
        out.with_name(out.name[:-5] + ".runs" if out.name.endswith(".json")
                      else out.name + ".runs")
    if getattr(executor, "name", None) == "ray":
        # Ray workers need paths that do not depend on this process's working folder
        wd = wd.resolve()
        src = str(Path(src).resolve()) if Path(src).exists() else src
    res = run_degradation(src, algo=algo, seeds=seeds, workers=workers, config=config,
                          total=length, eval_episodes=eval_episodes, max_steps=max_steps,
                          work_dir=wd, progress=progress, batch_runs=batch_runs,
                          pct_denominator=pct_denominator,
                          **({"executor": executor} if executor is not None else {}))
    data = res.to_json()
    data["command"] = current_command()
    data["work_dir"] = str(wd)
    data["workers"] = workers
    if executor is not None:
        data["executor"] = executor.describe()
    with atomic_path(out) as tmp:
        tmp.write_text(json.dumps(data, indent=1))
    return DegradationRun(res, out, wd, workers, data)


# ---- tables ---------------------------------------------------------------------------------

def tables(inputs: Sequence[PathLike] | PathLike, output: PathLike = "tables", *,
           plots: bool = True, force: bool = False,
           warn: Callable[[str], None] | None = None, stats: bool | None = None,
           reps: int | None = None):
    """The paper's tables from result files or folders of them (``oprl degradation`` JSON,
    learn-reward ``summary.json``, eval reports): markdown, JSON and CSV files and PNG learning
    curves in the folder ``output`` (see :mod:`oprl_cli.tables`). Returns a
    :class:`~oprl_cli.tables.TablesResult` (its ``path``: ``tables.md``)."""
    paths = [inputs] if _is_path(inputs) else list(inputs)
    return write_tables(paths, output, make_plots=plots, force=force,
                        warn=warn or (lambda s: None), stats=stats, reps=reps)
