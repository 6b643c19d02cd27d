"""What a labelling session asks, read and checked once for both faces: the terminal prompt
(:mod:`oprl_cli.interactive`) and the labelling page (:mod:`oprl_cli.web.server`).

A queries file gives fixed pairs (:func:`open_queries`); a pool gives candidates for live active
learning (:func:`open_pool`, :func:`open_model`, :func:`live_source`).
"""

from __future__ import annotations

import time

from oprl_cli.checks import check_model_fits
from oprl_cli.errors import OprlError
from oprl_cli.formats.common import sha256_file
from oprl_cli.formats.pool import read_pool
from oprl_cli.formats.queries import read_queries
from oprl_cli.interactive.live import (ActiveSource, LiveLearner, Speculator, labels_slice,
                                       open_live_session, session_settings)
from oprl_cli.interactive.session import Pair
from oprl_cli.reward.model import load_reward_model
from oprl_cli.reward.pool import check_labels_for_pool, check_pool_dataset, load_dataset_checked


def open_queries(path: str):
    """``(queries, dataset, dataset_path, pairs)``: the queries file, its dataset (checked by
    hash) and its pairs in order; a pair that reaches past the dataset's end is an error."""
    q = read_queries(path)
    ds, ds_path = load_dataset_checked(q.dataset, q.dataset_sha256, near=path)
    for i in range(len(q)):
        if q.start_a[i] + q.length[i] > len(ds) or q.start_b[i] + q.length[i] > len(ds):
            raise OprlError(f"{path}: query {i} reaches past the end of the dataset "
                            f"({len(ds)} rows)")
    pairs = [Pair(int(q.start_a[i]), int(q.start_b[i]), int(q.length[i]), int(q.pair_index[i]),
                  float(q.score[i])) for i in range(len(q))]
    return q, ds, ds_path, pairs


def open_pool(path: str):
    """``(pool, dataset, dataset_path)``: the pool and its dataset, checked against each other."""
    pool = read_pool(path)
    ds, ds_path = load_dataset_checked(pool.dataset, pool.dataset_sha256, near=path)
    check_pool_dataset(pool, ds)
    return pool, ds, ds_path


def open_model(path: str | None, ds):
    """``(model, sha256)`` of the starting reward model, checked against the dataset;
    ``(None, None)`` without one."""
    if not path:
        return None, None
    model = load_reward_model(path)
    sha = sha256_file(path)
    check_model_fits(model, ds, str(path))
    return model, sha


def check_epochs(epochs: int) -> None:
    if epochs < 0:
        raise OprlError(f"--epochs must be >= 0, got {epochs}")


def live_source(opt, ds, pool, store, log) -> ActiveSource:
    """The live source for one person: each pair is chosen by the model refitted with every
    answer before it. ``opt`` carries model, epochs, active, acq, seed, n and speculate. A
    session already in ``store``'s file is resumed by replaying its answers."""
    model, model_sha = open_model(opt.model, ds)
    check_epochs(opt.epochs)
    if len(store.labels):
        check_labels_for_pool(pool, store.labels, str(store.path))
    learner = LiveLearner(ds, pool, opt.acq, model, opt.seed, opt.epochs,
                          dataset_ref=pool.dataset, dataset_sha256=pool.dataset_sha256)
    settings = session_settings(pool, opt.model, model_sha, opt.acq, opt.seed, opt.epochs)
    first, resumed = open_live_session(store, settings)
    base = labels_slice(store.labels, slice(0, first))
    if resumed:
        rest = labels_slice(store.labels, slice(first, None))
        t0 = time.perf_counter()
        state = learner.replay(base, rest)
        log(f"live session resumed: replayed {len(rest)} answers in "
            f"{time.perf_counter() - t0:.1f} s to rebuild the model")
    else:
        state = learner.initial(base)
    if state.pair is None:
        raise OprlError(f"{opt.active}: every candidate pair has been asked already; make a "
                        "bigger pool (`oprl pool --pairs`)")
    spec = Speculator(learner, enabled=opt.speculate)
    return ActiveSource(learner, spec, opt.n, first, state)
