"""Relabel a dataset's rewards: a learned reward model, or a trivial or ground-truth reward.

Reward sources (``reward`` argument of :func:`relabel`):

* a reward-model file (``oprl fit-reward`` / ``learn-reward`` output): the posterior mean
  ``r(s)`` (ensemble mean or MC-dropout mean) of every transition's observation (and action,
  for state-action models), computed in chunks;
* ``zero``: 0 everywhere (the paper's "Zero" masking);
* ``avg``: the dataset mean of the ground-truth reward everywhere (the paper's "Avg");
* ``random``: a randomly initialised reward network (seeded), the no-information baseline;
* ``gt``: the ground truth: the stored rewards, or -- when the dataset was relabelled before --
  recomputed with the TASK_REWARDS function named by ``meta.gt_reward``;
* ``task:NAME``: a named task reward (``oprl_cli.envs.task_rewards``, e.g. ``task:orbit-ccw``)
  computed from every transition: the reward a policy trained on the task itself sees (the
  ceiling a learned reward for that task is compared with).

Normalisation (``normalize``), applied after computing the rewards, over the whole dataset:

* ``none``: as computed;
* ``standard``: ``(r - mean) / std`` -- zero mean, unit variance. A learned reward is only
  defined up to an offset and a scale (Bradley-Terry preferences see reward differences), so
  this puts every learned reward on a common scale;
* ``minmax``: ``(r - min) / (max - min)`` -- into [0, 1].

A constant reward (zero, avg) has no spread: ``standard`` and ``minmax`` then give 0 everywhere.
``meta.reward`` of the output records the source, the model's path and SHA-256, the
normalisation with its offset and scale, the raw statistics and the seed.

:func:`relabel_file` never loads the dataset whole: it reads observations chunk by chunk
through :class:`~oprl_cli.formats.dataset.DatasetReader`, holds only the new rewards, and writes
the output to a temporary file renamed at the end (datasets larger than memory).
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from oprl_cli.checks import check_model_fits
from oprl_cli.envs.task_rewards import get_task_reward
from oprl_cli.errors import OprlError
from oprl_cli.formats.common import Provenance, sha256_file
from oprl_cli.formats.dataset import DatasetReader, open_dataset, write_dataset, write_with_rewards
from oprl_cli.formats.dataset_type import Dataset
from oprl_cli.formats.sources import dataset_hash_path
from oprl_cli.reward.model import open_scorer, random_reward_model, resolve_precision


TRIVIAL = ("zero", "avg", "random", "gt")
TASK_PREFIX = "task:"
NORMALIZATIONS = ("none", "standard", "minmax")
CHUNK = 32768


def reward_record(meta: dict) -> dict:
    """``meta.reward`` as a dict (older or foreign datasets may store a string or nothing)."""
    r = meta.get("reward")
    if isinstance(r, dict):
        return r
    if isinstance(r, str) and r:
        return {"source": r}
    return {}


def is_relabelled(meta: dict) -> bool:
    """True when the stored rewards are not the raw ground truth."""
    rec = reward_record(meta)
    src = rec.get("source")
    if src in (None, "", "gt", "ground-truth", "env") or src == meta.get("gt_reward"):
        return rec.get("normalize", "none") not in (None, "none")
    return True


def ground_truth_rewards(ds: Dataset | DatasetReader,
                         chunk: int = CHUNK) -> tuple[np.ndarray, str]:
    """(GT rewards, how they were obtained) -- see the module docstring.

    ``ds`` is a dataset in memory or a :class:`DatasetReader`; a task reward is computed
    ``chunk`` rows at a time (task rewards are per-transition functions).
    """
    T = len(ds)
    if not is_relabelled(ds.meta):
        return ds.read(0, T, ("rewards",))["rewards"].astype(np.float32), "stored"
    name = ds.meta.get("gt_reward")
    if name in ("env", "environment"):
        raise OprlError(f"{ds.source or 'dataset'}: its rewards were relabelled "
                        f"({reward_record(ds.meta).get('source')}) and its ground truth is the "
                        "environment's reward, which cannot be recomputed from the data; relabel "
                        "the original dataset")
    if not name:
        raise OprlError(f"{ds.source or 'dataset'}: its rewards were relabelled "
                        f"({reward_record(ds.meta).get('source')}) and it records no gt_reward "
                        "to recompute the ground truth from; relabel the original dataset")
    r = task_rewards(ds, name, chunk)
    return r, f"task:{name}"


def task_rewards(ds: Dataset | DatasetReader, name: str, chunk: int = CHUNK) -> np.ndarray:
    """The task reward ``name`` of every transition of ``ds``, ``chunk`` rows at a time."""
    tr = get_task_reward(name)
    T = len(ds)
    r = np.empty(T, np.float32)
    for i in range(0, T, chunk):
        j = min(i + chunk, T)
        b = ds.read(i, j, ("observations", "actions", "next_observations"))
        part = np.asarray(tr.fn(b["observations"], b["actions"], b["next_observations"],
                                ds.meta), np.float32)
        if part.shape != (j - i,):
            raise OprlError(f"task reward {name} returned shape {part.shape} for {j - i} rows, "
                            f"expected ({j - i},)")
        r[i:j] = part
    return r


def model_rewards(model, ds: Dataset | DatasetReader, chunk: int = CHUNK,
                  progress: Callable[[int, int], None] | None = None) -> np.ndarray:
    """Posterior-mean rewards of every transition, ``chunk`` rows at a time (read from ``ds``,
    in memory or a :class:`DatasetReader`, one chunk at a time)."""
    T = len(ds)
    out = np.empty(T, np.float32)
    for i in range(0, T, chunk):
        j = min(i + chunk, T)
        b = ds.read(i, j, ("observations", "actions"))
        r = np.asarray(model.mean_rewards(b["observations"], b["actions"]), np.float32)
        out[i:j] = r.reshape(-1)
        if progress is not None:
            progress(j, T)
    if not np.isfinite(out).all():
        raise OprlError("the reward model produced NaN or infinite rewards; re-fit it")
    return out


def model_precision(model) -> str:
    """The arithmetic the model's rewards were computed in (``--precision``, resolved)."""
    return resolve_precision(None, getattr(model, "device", None))


def normalize_rewards(r: np.ndarray, how: str) -> tuple[np.ndarray, dict]:
    """Apply ``how`` (none / standard / minmax); returns the rewards and offset/scale used."""
    if how not in NORMALIZATIONS:
        raise OprlError(f"unknown --normalize '{how}'; choose one of {', '.join(NORMALIZATIONS)}")
    r = np.asarray(r, np.float64)
    if how == "none":
        off, scale = 0.0, 1.0
    elif how == "standard":
        off, scale = float(r.mean()), float(r.std())
    else:
        off, scale = float(r.min()), float(r.max() - r.min())
    if scale <= 1e-12:  # constant reward: no spread to normalise
        out = np.zeros_like(r) if how != "none" else r
        scale = 1.0
    else:
        out = (r - off) / scale
    return out.astype(np.float32), {"offset": off, "scale": scale}


def _stats(r: np.ndarray) -> dict:
    r = np.asarray(r, np.float64)
    return {"mean": float(r.mean()), "std": float(r.std()), "min": float(r.min()),
            "max": float(r.max())}


def relabel(ds: Dataset, reward: str, *, normalize: str = "none", seed: int = 0,
            chunk: int = CHUNK, progress: Callable[[int, int], None] | None = None) -> Dataset:
    """A copy of ``ds`` with rewards from ``reward`` (a name in TRIVIAL or a model path)."""
    r, rec = relabel_rewards(ds, reward, normalize=normalize, seed=seed, chunk=chunk,
                             progress=progress)
    return ds.with_rewards(r, rec)


def relabel_rewards(ds: Dataset | DatasetReader, reward: str, *, normalize: str = "none",
                    seed: int = 0, chunk: int = CHUNK,
                    progress: Callable[[int, int], None] | None = None) -> tuple[np.ndarray, dict]:
    """The new rewards of ``ds`` (in memory or a :class:`DatasetReader`) and their
    ``meta.reward`` record; only the rewards (4 bytes a step) are held in memory."""
    if normalize not in NORMALIZATIONS:
        raise OprlError(f"unknown --normalize '{normalize}'; choose one of "
                        f"{', '.join(NORMALIZATIONS)}")
    rec: dict = {"source": reward, "previous": reward_record(ds.meta) or None,
                 "gt_reward": ds.meta.get("gt_reward")}
    T = len(ds)
    if reward == "zero":
        r = np.zeros(T, np.float32)
    elif reward == "avg":
        gt, how = ground_truth_rewards(ds)
        r = np.full(T, float(gt.astype(np.float64).mean()), np.float32)
        rec["gt_from"] = how
    elif reward == "gt":
        r, how = ground_truth_rewards(ds)
        rec["gt_from"] = how
    elif reward.startswith(TASK_PREFIX):
        r = task_rewards(ds, reward[len(TASK_PREFIX):], chunk)
        rec["task"] = reward[len(TASK_PREFIX):]
    elif reward == "random":
        model = random_reward_model(ds.obs_dim, ds.act_dim, seed, discrete_actions=ds.discrete)
        r = model_rewards(model, ds, chunk, progress)
        rec["seed"] = int(seed)
        rec["precision"] = model_precision(model)
    else:
        p = Path(reward)
        if not p.exists():
            raise OprlError(f"{reward}: --reward is neither one of {', '.join(TRIVIAL)} nor an "
                            "existing reward-model file")
        model = open_scorer(p)  # on the CPU in float32: without importing torch
        check_model_fits(model, ds, reward, f"the dataset {ds.source or ''}".strip())
        r = model_rewards(model, ds, chunk, progress)
        rec["precision"] = model_precision(model)
        rec.update({"source": "model", "model": str(reward), "model_sha256": sha256_file(p),
                    "model_kind": getattr(getattr(model, "config", None), "kind", None)})
    if progress is not None and reward not in ("random",) and rec["source"] != "model":
        progress(T, T)
    rec["raw"] = _stats(r) if T else {}
    r, nz = normalize_rewards(r, normalize)
    rec["normalize"] = normalize
    rec.update(nz)
    return r, rec


def output_format_for(ds: Dataset | DatasetReader, out: str | os.PathLike | None) -> str:
    """Keep the input's format; an explicit ``.h5`` / ``.hdf5`` output means oprl HDF5."""
    if out is not None and str(out).endswith((".h5", ".hdf5")):
        return "hdf5"
    return "minari" if ds.source_format == "minari" else "hdf5"


@dataclass
class Relabelled:
    """What :func:`relabel_file` wrote: the output's metadata (``meta["reward"]`` says what was
    done) and its number of steps."""

    meta: dict
    steps: int

    def __len__(self) -> int:
        return self.steps


def relabel_file(src: str, reward: str, out: str | os.PathLike, *, normalize: str = "none",
                 seed: int = 0, progress: Callable[[int, int], None] | None = None,
                 ds: Dataset | None = None, chunk: int = CHUNK,
                 fmt: str | None = None) -> tuple[Path, Relabelled]:
    """Relabel ``src`` into ``out`` (in the input's format, with provenance) in chunks.

    The dataset is never loaded whole: observations are read ``chunk`` rows at a time to
    compute the rewards, and the output -- a copy of the input with its rewards rewritten, or
    an oprl HDF5 file written chunk by chunk -- goes to a temporary file renamed at the end.
    ``ds`` (a dataset already in memory) skips reading. ``fmt`` (minari / hdf5) overrides the
    output format.
    """
    inputs = [dataset_hash_path(src)]
    if reward not in TRIVIAL and not reward.startswith(TASK_PREFIX):
        inputs.append(Path(reward))
    with (contextlib.nullcontext(ds) if ds is not None else open_dataset(src)) as rd:
        r, rec = relabel_rewards(rd, reward, normalize=normalize, seed=seed, chunk=chunk,
                                 progress=progress)
        prov = Provenance.make(inputs=inputs, seed=seed if reward == "random" else None)
        meta = dict(rd.meta)
        meta["reward"] = rec
        fmt = fmt or output_format_for(rd, out)
        if isinstance(rd, Dataset):
            path = write_dataset(rd.with_rewards(r, rec), out, prov, fmt=fmt)
        else:
            path = write_with_rewards(rd, r, meta, out, prov, fmt=fmt)
    return Path(path), Relabelled(meta, int(r.shape[0]))
