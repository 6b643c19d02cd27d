"""The `policy` kind: a trained policy network, weights + JSON config in HDF5 (no pickle).

A policy file is self-contained for evaluation: the actor's weights (group ``actor/``), the
affine maps from environment units to what the network sees (``obs_shift`` ...), the actor's
architecture (attr ``policy``), the algorithm and its config, the observation / action shapes,
the training dataset's SHA-256 and the evaluation environment recorded in the dataset.

A training *checkpoint* is a policy file with one more group, ``train_state/``: every network,
optimizer state and the random generator state, so that a resumed run continues exactly.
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
from oprl_cli.formats.weights import read_weights, write_weights

NORM_FIELDS = ("obs_shift", "obs_scale", "act_shift", "act_scale")

SCHEMA = Schema(
    kind="policy",
    version=1,
    fields=(
        Field("obs_shift", "float32", "(obs_dim,)", "subtracted from each observation before the "
              "network (the training data's mean)"),
        Field("obs_scale", "float32", "(obs_dim,)", "the shifted observation is divided by this "
              "(the training data's standard deviation)"),
        Field("act_shift", "float32", "(act_dim,)", "env action = act_shift + act_scale * "
              "network action (network actions live in [-1, 1]); absent for discrete actions",
              required=False),
        Field("act_scale", "float32", "(act_dim,)", "see `act_shift`", required=False),
    ),
    attrs=(
        Attr("algo", "str", "training algorithm: `awr`, `iql`, `cql`, `bcq`, `bear` or `bc`"),
        Attr("policy", "json", "actor architecture: `kind` (`gaussian`, `tanh-gaussian`, "
             "`categorical`, `bcq`, `bear`), `obs_dim`, `act_dim`, `hidden`, `std`, "
             "`tanh_mean`, ..."),
        Attr("config", "json", "the algorithm's full config (hyperparameters)"),
        Attr("spaces", "json", "`obs_dim`, `act_dim` (choices when discrete), `discrete`, "
             "action bounds `low` / `high` (null = unbounded)"),
        Attr("dataset", "str", "training dataset path or Minari id, as given"),
        Attr("dataset_sha256", "str", "SHA-256 of the training dataset"),
        Attr("eval_env_spec", "json", "evaluation environment recorded in the dataset (gymnasium "
             "EnvSpec as JSON) or null"),
        Attr("dataset_meta", "json", "the dataset's metadata needed for evaluation: `name`, "
             "`task`, `gt_reward`, `eval_episode_steps`, `ref_min_score`, `ref_max_score`, "
             "`goal`, `maze_map`, `reward` (how the training rewards were made), ..."),
        Attr("training", "json", "`units` done / `total` (iterations for AWR, gradient steps "
             "otherwise), `unit`, `seed`, `threads`, `wall_s`, last metrics"),
        Attr("checkpoint", "json", "present only in checkpoints: `units` done and `total`",
             required=False),
    ),
    groups=("actor", "train_state"),
)


@dataclass
class PolicyFile:
    algo: str
    policy: dict  # ActorConfig as JSON
    config: dict
    spaces: dict
    dataset: str
    dataset_sha256: str
    eval_env_spec: dict | None
    dataset_meta: dict
    training: dict
    actor_state: dict[str, np.ndarray]  # includes the NORM_FIELDS buffers
    train_state: dict[str, np.ndarray] | None = None
    train_meta: dict | None = None  # JSON description of train_state (see rl.base.flatten_state)
    checkpoint: dict | None = None
    provenance: dict = field(default_factory=dict)
    path: str = ""


def write_policy(pf: PolicyFile, path: str | os.PathLike, prov: Provenance) -> Path:
    """Write a policy (or checkpoint, when ``train_state`` is set) atomically."""
    attrs = {"algo": pf.algo, "policy": pf.policy, "config": pf.config, "spaces": pf.spaces,
             "dataset": pf.dataset, "dataset_sha256": pf.dataset_sha256,
             "eval_env_spec": json.dumps(jsonable(pf.eval_env_spec)),
             "dataset_meta": jsonable(pf.dataset_meta), "training": jsonable(pf.training)}
    if pf.checkpoint is not None:
        attrs["checkpoint"] = pf.checkpoint
    path = Path(path)
    with create_h5(path, SCHEMA, prov, attrs) as h5:
        weights = {}
        for k, v in pf.actor_state.items():
            v = np.asarray(v.detach().cpu().numpy() if hasattr(v, "detach") else v)
            if k in NORM_FIELDS:
                if v.size:  # discrete policies have no action maps
                    h5.create_dataset(k, data=v.astype(np.float32))
            else:
                weights[k] = v
        write_weights(h5.create_group("actor"), weights)
        if pf.train_state is not None:
            g = h5.create_group("train_state")
            write_weights(g, pf.train_state)
            g.attrs["meta"] = json.dumps(pf.train_meta or {})
    return path


def read_policy(path: str | os.PathLike, with_train_state: bool = False) -> PolicyFile:
    p = str(path)
    with open_kind(path, SCHEMA) as (h5, bound):
        pol = json_attr(h5, "policy")
        if not isinstance(pol, dict) or "kind" not in pol:
            raise FormatError(p, "attribute 'policy' is not a policy description",
                              "re-create the file with `oprl train-policy`")
        state = read_weights(h5["actor"], p) if "actor" in h5 else None
        if state is None:
            raise FormatError(p, "has no 'actor' weights group", "re-create the file")
        for k in NORM_FIELDS:
            if k in h5:
                state[k] = read_array(h5, k, p, np.float32)
            else:
                state[k] = np.zeros(0, np.float32)
        if int(bound.get("obs_dim", -1)) != int(pol.get("obs_dim", -2)):
            raise FormatError(p, f"obs_shift has {bound.get('obs_dim')} entries but the policy "
                              f"expects {pol.get('obs_dim')} observation dimensions",
                              "the file is inconsistent; re-create it")
        ts = tm = None
        if with_train_state and "train_state" in h5:
            ts = read_weights(h5["train_state"], p)
            tm = json.loads(str_attr(h5["train_state"], "meta", "{}"))
        return PolicyFile(
            algo=str_attr(h5, "algo", ""), policy=pol, config=json_attr(h5, "config", {}) or {},
            spaces=json_attr(h5, "spaces", {}) or {}, dataset=str_attr(h5, "dataset", ""),
            dataset_sha256=str_attr(h5, "dataset_sha256", ""),
            eval_env_spec=json_attr(h5, "eval_env_spec", None),
            dataset_meta=json_attr(h5, "dataset_meta", {}) or {},
            training=json_attr(h5, "training", {}) or {}, actor_state=state,
            train_state=ts, train_meta=tm, checkpoint=json_attr(h5, "checkpoint", None),
            provenance=read_provenance(h5), path=p)



def describe(h5, path: str) -> dict:
    """Extra fields for `oprl info` (called with the open, validated file)."""
    pol = json_attr(h5, "policy", {}) or {}
    tr = json_attr(h5, "training", {}) or {}
    meta = json_attr(h5, "dataset_meta", {}) or {}
    env = json_attr(h5, "eval_env_spec", None) or {}
    rew = meta.get("reward")
    out = {"algo": str_attr(h5, "algo"),
           "policy": f"{pol.get('kind')} {pol.get('obs_dim')} -> {pol.get('act_dim')}, hidden "
                     f"{pol.get('hidden')}",
           "dataset": str_attr(h5, "dataset"), "eval_env": env.get("id"),
           "trained": f"{tr.get('units')}/{tr.get('total')} {tr.get('unit')}s, seed "
                      f"{tr.get('seed')}, {tr.get('wall_s')} s",
           "training_reward": rew.get("source") if isinstance(rew, dict) else rew,
           # the algorithm's full config (defaults, --set fields and a preset's choices alike)
           "config": json_attr(h5, "config", {}) or {}}
    ck = json_attr(h5, "checkpoint", None)
    if ck:
        out["checkpoint"] = f"at {ck.get('units')}/{ck.get('total')}"
    return out
