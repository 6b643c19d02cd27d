"""The training driver: dataset -> algorithm -> policy file, with checkpoints and resume.

:func:`train` seeds torch, sets the thread count, builds the algorithm from its config, loads
the whole dataset into tensors and runs ``total`` training units (AWR: iterations; others:
gradient steps). Every ``checkpoint_every`` units (and at least every 5 minutes) it writes a
checkpoint beside the output (:func:`oprl_cli.paths.checkpoint_path_for`); a later call with the same dataset,
algorithm, config and seed resumes from it and gives the same result as an uninterrupted run.
:func:`save_policy` writes the `policy` file.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from oprl_cli.device import current_device
from oprl_cli.errors import OprlError
from oprl_cli.formats.common import Provenance
from oprl_cli.formats.policy import PolicyFile, read_policy, write_policy
from oprl_cli.rl import algorithm_class, algorithm_names, get_algorithm
from oprl_cli.rl.base import (Algorithm, config_from_dict, config_to_dict, flatten_state,
                              unflatten_state)
from oprl_cli.rl.data import Normalization, ReplayBuffer, Spaces
from oprl_cli.runtime import deferred_interrupt, set_threads, tune_allocator

CHECKPOINT_MAX_AGE_S = 300.0


def default_threads(algo=None) -> int:
    """torch threads for training ``name`` when none are asked for: 1.

    The networks here are small (batch 256, 64-400 units): a step is many short kernels, and
    every parallel region pays an OpenMP wake-up, which under oprl's ``OMP_WAIT_POLICY=PASSIVE``
    (set by :func:`oprl_cli.runtime.configure` so that shared machines do not spin) costs more than a
    second thread gains (``benchmarks/bench_rl.py``; the numbers: PERFORMANCE.md, "Measurements
    behind defaults"). ``--threads`` overrides.
    """
    return 1

def make_config(algo, overrides: dict | None = None):
    """The config dataclass of ``algo`` (a class or a name) with ``overrides``."""
    return config_from_dict(algorithm_class(algo).config_class, overrides)


def build(algo, ds, config) -> tuple[Algorithm, Spaces, Normalization]:
    """The algorithm ``algo`` (a class or a name) built for dataset ``ds`` with ``config``."""
    algo_cls = algorithm_class(algo)
    name = algo_cls.name
    spaces = Spaces.from_dataset(ds)
    if spaces.discrete and not algo_cls.discrete_ok:
        ok = ", ".join(k for k in algorithm_names() if get_algorithm(k).discrete_ok)
        raise OprlError(f"{ds.source or 'dataset'}: has discrete actions, which {name} does not "
                        f"support; use one of {ok}")
    norm = Normalization.from_dataset(ds, spaces, getattr(config, "normalize_obs", True))
    return algo_cls(config, spaces, norm), spaces, norm


@dataclass
class TrainResult:
    algo: Algorithm
    name: str
    config: object
    spaces: Spaces
    seed: int
    units: int  # units done
    total: int
    wall_s: float
    threads: int
    metrics: dict = field(default_factory=dict)  # mean of the last reporting window
    resumed_from: int | None = None
    dataset: str = ""
    dataset_sha256: str = ""
    dataset_meta: dict = field(default_factory=dict)

    @property
    def unit(self) -> str:
        return self.algo.unit


ProgressFn = Callable[[int, int, dict], None]


def train(ds, algo, *, device=None, **kw) -> TrainResult:
    """Train algorithm ``algo`` (its class; a name is looked up once here) on dataset ``ds`` on
    ``device`` (``auto`` / ``cpu`` / ``cuda[:N]``; default the process's,
    :func:`oprl_cli.device.current_device`); the keywords are :func:`_train`'s.

    Off the CPU the networks are built (initialised) on the CPU, then they and the dataset's
    tensors are moved to the device, and tensors made during training default to it. Every
    random draw is the CPU generator's (:func:`oprl_cli.device.cpu_draw`), so a seed trains
    the same model on every device, up to float rounding, and the files written are the same
    CPU arrays. (CUDA runs have not been measured or tested: no GPU was available.)"""
    cls = algorithm_class(algo)
    dev = current_device(device)
    if dev.type == "cpu":
        return _train(ds, cls, **kw)
    with torch.device(dev):
        return _train(ds, cls, _device=dev, **kw)


def _move_to(dev, algo: Algorithm, buffer: ReplayBuffer) -> None:
    for m in algo.modules().values():
        m.to(dev)
    for k, v in list(vars(buffer).items()):
        if isinstance(v, torch.Tensor):
            setattr(buffer, k, v.to(dev))


def _train(ds, cls: type, *, config=None, total: int | None = None, seed: int = 0,
          threads: int | None = None, checkpoint: str | Path | None = None,
          checkpoint_every: int | None = None, resume: bool = True,
          dataset_ref: str = "", dataset_sha256: str = "",
          progress: ProgressFn | None = None, report_every_s: float = 0.25,
          on_unit: Callable[[int, dict], None] | None = None,
          on_build: Callable[[Algorithm], None] | None = None, _device=None) -> TrainResult:
    """Train the algorithm class ``cls`` on dataset ``ds``; see the module docstring.

    ``config``: a config dataclass or dict of overrides. ``progress(units_done, total, metrics)``
    is called about every ``report_every_s`` seconds. ``on_unit(units_done, metrics)`` after
    every unit (tests use it to interrupt a run). ``on_build(algorithm)`` once the algorithm is
    built, on the CPU, before it is moved to the device (``benchmarks/awr_curve.py`` uses it to
    evaluate the actor during training).
    """
    name = cls.name
    if config is None or isinstance(config, dict):
        config = make_config(cls, config)
    total = cls.default_length if total is None else int(total)
    every = cls.checkpoint_every if checkpoint_every is None else int(checkpoint_every)
    n_threads = set_threads(default_threads(cls) if threads is None else threads)
    tune_allocator()
    torch.manual_seed(seed)
    np.random.seed(seed % (2 ** 32))
    with torch.device("cpu"):  # initial weights from the CPU's generator, on every device
        algo, spaces, norm = build(cls, ds, config)
    if on_build is not None:
        on_build(algo)
    buffer = ReplayBuffer(ds, norm, spaces, getattr(config, "recent_transitions", 0))
    if _device is not None:
        _move_to(_device, algo, buffer)
    done = 0
    resumed = None
    wall_before = 0.0
    ckpt = Path(checkpoint) if checkpoint is not None else None
    if ckpt is not None and ckpt.exists() and resume:
        done, wall_before = _resume(ckpt, algo, name, config, seed, dataset_sha256)
        resumed = done
    res = TrainResult(algo, name, config, spaces, seed, done, total, wall_before, n_threads,
                      resumed_from=resumed, dataset=dataset_ref, dataset_sha256=dataset_sha256,
                      dataset_meta=dict(ds.meta))
    algo.total_units = total  # AWR: no look-ahead critic phase past the last iteration
    algo.prepare(buffer)
    t0 = time.perf_counter()
    last_report = 0.0
    last_ckpt = t0
    acc: dict[str, float] = {}
    n_acc = 0
    if progress is not None:
        progress(done, total, {})
    try:
        while done < total:
            m = algo.train_unit(buffer)
            done += 1
            for k, v in m.items():
                acc[k] = acc.get(k, 0.0) + v
            n_acc += 1
            if on_unit is not None:
                on_unit(done, m)
            now = time.perf_counter()
            if ckpt is not None and (done % every == 0 or now - last_ckpt > CHECKPOINT_MAX_AGE_S) \
                    and done < total:
                res.units = done
                res.wall_s = wall_before + now - t0
                write_checkpoint(res, ckpt)
                last_ckpt = time.perf_counter()
            if progress is not None and (now - last_report >= report_every_s or done == total):
                res.metrics = {k: v / n_acc for k, v in acc.items()}
                acc, n_acc = {}, 0
                progress(done, total, res.metrics)
                last_report = now
    finally:
        algo.finish()
    if n_acc:
        res.metrics = {k: v / n_acc for k, v in acc.items()}
    res.units = done
    res.wall_s = wall_before + time.perf_counter() - t0
    bad = [k for k, v in res.metrics.items() if not np.isfinite(v)]
    if bad:
        raise OprlError(f"{name} diverged (non-finite {', '.join(bad)}); lower the learning rates "
                        "or normalise the rewards (`oprl relabel --normalize standard`)")
    return res


# ---- policy files and checkpoints ------------------------------------------------------------

def _policy_file(res: TrainResult, with_state: bool) -> PolicyFile:
    actor_state = {k: v.detach().cpu().numpy() for k, v in res.algo.actor.state_dict().items()}
    meta = res.dataset_meta
    training = {"units": res.units, "total": res.total, "unit": res.unit, "seed": res.seed,
                "threads": res.threads, "wall_s": round(res.wall_s, 3),
                "step_loop": getattr(res.algo, "step_loop", "torch"),
                "metrics": res.metrics, "resumed_from": res.resumed_from}
    pf = PolicyFile(algo=res.name, policy=res.algo.actor.config_json(),
                    config=config_to_dict(res.config), spaces=res.spaces.to_json(),
                    dataset=res.dataset, dataset_sha256=res.dataset_sha256,
                    eval_env_spec=meta.get("eval_env_spec"), dataset_meta=meta,
                    training=training, actor_state=actor_state)
    if with_state:
        arrays, tmeta = flatten_state(res.algo.state_dict())
        arrays["rng/torch"] = torch.get_rng_state().numpy()
        pf.train_state = arrays
        pf.train_meta = tmeta
        pf.checkpoint = {"units": res.units, "total": res.total}
    return pf


def save_policy(res: TrainResult, path: str | Path, prov: Provenance) -> Path:
    pf = _policy_file(res, False)
    with deferred_interrupt():
        return write_policy(pf, path, prov)


def write_checkpoint(res: TrainResult, path: str | Path) -> Path:
    prov = Provenance.make(seed=res.seed)
    if res.dataset_sha256:
        prov.inputs = {res.dataset: res.dataset_sha256}
    pf = _policy_file(res, True)
    with deferred_interrupt():
        return write_policy(pf, path, prov)


def _resume(ckpt: Path, algo: Algorithm, name: str, config, seed: int,
            dataset_sha256: str) -> tuple[int, float]:
    pf = read_policy(ckpt, with_train_state=True)
    if pf.train_state is None or pf.checkpoint is None:
        raise OprlError(f"{ckpt}: is a policy file, not a checkpoint; move it away or pass "
                        "--restart")
    why = []
    if pf.algo != name:
        why.append(f"algorithm {pf.algo}")
    if dataset_sha256 and pf.dataset_sha256 and pf.dataset_sha256 != dataset_sha256:
        why.append("another dataset")
    if int(pf.training.get("seed", seed)) != seed:
        why.append(f"seed {pf.training.get('seed')}")
    cur = config_to_dict(config)
    # a field added since the checkpoint was written counts as its default there
    saved = {**config_to_dict(type(config)()), **pf.config}
    diff = sorted(k for k in set(cur) | set(saved) if cur.get(k) != saved.get(k))
    if diff:
        why.append("config " + ", ".join(diff))
    if why:
        raise OprlError(f"{ckpt}: checkpoint of a different run ({'; '.join(why)}); delete it or "
                        "pass --restart to start over")
    arrays = dict(pf.train_state)
    rng = arrays.pop("rng/torch", None)
    try:
        algo.load_state_dict(unflatten_state(arrays, pf.train_meta or {}))
    except (KeyError, RuntimeError, ValueError) as e:
        raise OprlError(f"{ckpt}: checkpoint does not fit this algorithm ({e}); delete it or "
                        "pass --restart") from e
    if rng is not None:
        torch.set_rng_state(torch.from_numpy(np.ascontiguousarray(rng)))
    return int(pf.checkpoint["units"]), float(pf.training.get("wall_s", 0.0))
