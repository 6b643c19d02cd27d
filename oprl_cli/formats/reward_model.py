"""The `reward-model` kind: a fitted Bradley-Terry reward model as weights + JSON config.

No pickle: the networks are plain float32 tensors in a ``weights`` group (one dataset per
tensor, written by :mod:`oprl_cli.formats.weights`, with its key and shape table), the
architecture and training hyperparameters are a JSON ``config`` attribute, and the training
metrics a JSON ``metrics`` attribute. Every posterior network is stacked along the first axis:
``weights/layers.<i>.weight`` has shape ``(M, in, out)``. See ``formats/reward-model.md``.

This module reads and writes the file only (numpy in, numpy out); the model itself lives in
:mod:`oprl_cli.reward.model`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from oprl_cli.errors import FormatError
from oprl_cli.formats.common import (Provenance, create_h5, json_attr, jsonable, open_kind,
                                     read_provenance, str_attr)
from oprl_cli.formats.schema import Attr, Field, Schema
from oprl_cli.formats.weights import read_weights, write_weights

SCHEMA = Schema(
    kind="reward-model",
    version=1,
    fields=(
        Field("weights/input.mean", "float32", "(D,)", "per-feature mean subtracted from the "
              "input (state, then action when `use_actions`)"),
        Field("weights/input.std", "float32", "(D,)", "per-feature scale the centred input is "
              "divided by (positive)"),
        Field("weights/layers.0.weight", "float32", "(M, D, H0)", "first layer of all M stacked "
              "networks; layer `i` is `weights/layers.<i>.weight` `(M, in_i, out_i)` with bias "
              "`weights/layers.<i>.bias` `(M, out_i)`, ReLU between layers, the last layer has "
              "`out = 1`"),
        Field("weights/layers.0.bias", "float32", "(M, H0)", "first layer's biases"),
    ),
    attrs=(
        Attr("config", "json", "`RewardConfig`: `kind` (ensemble or dropout), `members`, "
             "`hidden` (list of widths), `use_actions`, `dropout`, `mc_samples`, `lr`, "
             "`epochs`, `batch_size`, `beta`, `bootstrap`, `normalize`"),
        Attr("obs_dim", "int", "observation size the model expects"),
        Attr("act_dim", "int", "action size (number of choices for a discrete space)"),
        Attr("discrete_actions", "int", "1 when actions are indices (one-hot encoded as input)"),
        Attr("metrics", "json", "training metrics of the fit that produced the file: "
             "`train_loss`, `train_accuracy`, `pairs` (labelled pairs trained on), "
             "`equal_pairs`, `answers` (the labels file's answers by kind: `total`, `A`, `B`, "
             "`equal`, `skipped`), `epochs` (this fit), `epochs_total` (with the warm-start "
             "model's), `steps`, `fit_s`, and `heldout_accuracy`/`heldout_pairs`/"
             "`heldout_pool`/`heldout_pool_via` when held-out pairs were measured (the pool "
             "given with --pool, or found through the labels' provenance); keys a file does not "
             "have were not recorded by the oprl that wrote it", required=False),
        Attr("dataset", "str", "the dataset it was fitted on, as given", required=False),
        Attr("dataset_sha256", "str", "SHA-256 of that dataset's data file", required=False),
        Attr("labels", "str", "the labels file it was fitted on", required=False),
    ),
    groups=("weights",),
)


def write_reward_model(path, *, config: dict, obs_dim: int, act_dim: int,
                       discrete_actions: bool, state: dict[str, np.ndarray], prov: Provenance,
                       metrics: dict | None = None, extra: dict | None = None) -> Path:
    """Write a reward-model file atomically. ``state``: tensor name -> float32 array."""
    attrs = {"config": json.dumps(config, sort_keys=True), "obs_dim": int(obs_dim),
             "act_dim": int(act_dim), "discrete_actions": int(bool(discrete_actions)),
             "metrics": json.dumps(jsonable(metrics or {}), sort_keys=True)}
    for k, v in (extra or {}).items():
        if v is not None:
            attrs[k] = v
    path = Path(path)
    with create_h5(path, SCHEMA, prov, attrs) as h5:
        g = h5.create_group("weights")
        write_weights(g, {k: np.asarray(v, np.float32) for k, v in state.items()})
    return path


def read_reward_model(path) -> dict:
    """Read and validate a reward-model file: a dict with ``config`` (dict), ``obs_dim``,
    ``act_dim``, ``discrete_actions``, ``state`` (name -> array), ``metrics``, ``dataset``,
    ``dataset_sha256``, ``provenance``. Raises :class:`FormatError` on any problem."""
    p = str(path)
    with open_kind(path, SCHEMA) as (h5, _bound):
        cfg = json_attr(h5, "config")
        if not isinstance(cfg, dict):
            raise FormatError(p, "attribute 'config' is not a JSON object",
                              "re-create the file with oprl fit-reward")
        out = {"config": cfg}
        for k in ("obs_dim", "act_dim", "discrete_actions"):
            try:
                out[k] = int(h5.attrs[k])
            except (TypeError, ValueError) as e:
                raise FormatError(p, f"attribute '{k}' is not an integer",
                                  "re-create the file with oprl fit-reward") from e
        if out["obs_dim"] < 1 or out["act_dim"] < 0:
            raise FormatError(p, f"has obs_dim {out['obs_dim']}, act_dim {out['act_dim']}",
                              "re-create the file with oprl fit-reward")
        out["discrete_actions"] = bool(out["discrete_actions"])
        out["metrics"] = json_attr(h5, "metrics", {}) or {}
        out["dataset"] = str_attr(h5, "dataset")
        out["dataset_sha256"] = str_attr(h5, "dataset_sha256")
        out["labels"] = str_attr(h5, "labels")
        out["provenance"] = read_provenance(h5)
        g = h5["weights"]
        if not hasattr(g, "keys"):
            raise FormatError(p, "'weights' is not a group", "re-create the file")
        try:
            state = read_weights(g, p)
        except OSError as e:  # a damaged chunk inside an otherwise valid file
            raise FormatError(p, f"cannot read the weights ({e})", "re-create the file") from e
        for k, v in state.items():
            if v.dtype.kind != "f":
                raise FormatError(p, f"tensor '{k}' has dtype {v.dtype}, expected float32",
                                  "re-create the file with oprl fit-reward")
        out["state"] = {k: v.astype(np.float32, copy=False) for k, v in state.items()}
    return out


