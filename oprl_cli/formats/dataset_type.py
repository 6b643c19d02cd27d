"""The `dataset` kind's in-memory form and schema: :class:`Dataset` (flat transitions with
episode boundaries), the oprl HDF5 schema and the field names every reader and writer uses.

In memory a dataset is flat (one row per transition) with episode boundaries marked by
``terminals | timeouts``: the last transition of every episode has one of the two set, and no
other transition does. ``next_observations[t]`` is the observation after ``actions[t]``.
Reading and writing: :mod:`oprl_cli.formats.dataset`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from oprl_cli.errors import FormatError
from oprl_cli.formats.schema import Attr, Field, Schema


SCHEMA = Schema(
    kind="dataset",
    version=1,
    fields=(
        Field("observations", "float32", "(T, obs_dim)", "observation before each transition"),
        Field("next_observations", "float32", "(T, obs_dim)", "observation after each transition"),
        Field("actions", "number", "(T, ...)", "action taken: float32 `(T, act_dim)` for a box "
              "action space, int64 `(T,)` for a discrete one"),
        Field("rewards", "float32", "(T,)", "reward of each transition (ground truth unless "
              "relabelled; see `meta.reward`)"),
        Field("terminals", "bool", "(T,)", "the episode ended in a terminal state here"),
        Field("timeouts", "bool", "(T,)", "the episode was cut here (time limit, end of data)"),
        Field("episode_starts", "int64", "(E,)", "row of each episode's first transition, "
              "increasing, first is 0"),
    ),
    attrs=(
        Attr("meta", "json", "dataset metadata: `name`, `task`, `env_spec`, `eval_env_spec`, "
             "`ref_min_score`, `ref_max_score`, `observation_space`, `action_space`, `reward`, "
             "`description`"),
    ),
    groups=("infos",),
)


MINARI_META_ATTR = "oprl_meta"


#: per-step arrays of a dataset, as :meth:`Dataset.read` / :meth:`DatasetReader.read` name them
FIELDS = ("observations", "next_observations", "actions", "rewards", "terminals", "timeouts")


#: rows per chunk when streaming a dataset (about 1-10 MB per array for typical widths)
CHUNK_ROWS = 1 << 16


@dataclass
class Dataset:
    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    next_observations: np.ndarray
    infos: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    source: str = ""  # path or id it was read from
    source_format: str = ""  # "minari", "hdf5" (oprl) or "d4rl"
    provenance: dict = field(default_factory=dict)

    def __post_init__(self):
        self.check()

    # ---- structure -------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.rewards.shape[0])

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def discrete(self) -> bool:
        return self.actions.ndim == 1

    @property
    def act_dim(self) -> int:
        """Action size: the vector size, or the number of choices for a discrete space."""
        if self.discrete:
            sp = self.meta.get("action_space") or {}
            return int(sp.get("n", int(self.actions.max()) + 1 if len(self) else 0))
        return int(self.actions.shape[1])

    @property
    def episode_ends(self) -> np.ndarray:
        """Exclusive end row of each episode."""
        return np.flatnonzero(self.terminals | self.timeouts) + 1

    @property
    def episode_starts(self) -> np.ndarray:
        ends = self.episode_ends
        return np.concatenate([[0], ends[:-1]]).astype(np.int64)

    @property
    def num_episodes(self) -> int:
        return int(self.episode_ends.shape[0])

    def episodes(self) -> list[tuple[int, int]]:
        return list(zip(self.episode_starts.tolist(), self.episode_ends.tolist()))

    def check(self, path: str | None = None) -> None:
        """Invariants; raises FormatError naming ``path`` (or the source)."""
        where = path or self.source or None
        T = self.rewards.shape[0]
        if self.observations.ndim != 2:
            raise FormatError(where, f"observations must be 2-D (T, obs_dim), got shape "
                              f"{self.observations.shape}", "flatten observations first")
        for name in ("observations", "next_observations", "actions", "terminals", "timeouts"):
            a = getattr(self, name)
            if a.shape[0] != T:
                raise FormatError(where, f"'{name}' has {a.shape[0]} rows but 'rewards' has {T}",
                                  "all per-step arrays must have one row per transition")
        if self.next_observations.shape != self.observations.shape:
            raise FormatError(where, "next_observations and observations differ in shape",
                              "re-create the dataset")
        for k, v in self.infos.items():
            if v.shape[0] != T:
                raise FormatError(where, f"info '{k}' has {v.shape[0]} rows, expected {T}",
                                  "infos must have one row per transition")
        if T and not np.isfinite(self.rewards).all():
            n = int((~np.isfinite(self.rewards)).sum())
            raise FormatError(where, f"{n} rewards are NaN or infinite",
                              "clean the rewards or relabel with `oprl relabel`")
        if T and not (self.terminals[-1] or self.timeouts[-1]):
            # the data simply stops: mark the cut
            self.timeouts = self.timeouts.copy()
            self.timeouts[-1] = True

    def read(self, start: int, stop: int, fields=FIELDS) -> dict[str, np.ndarray]:
        """Rows ``[start, stop)`` of ``fields`` (names of :data:`FIELDS` or ``infos/<key>``);
        the same call as :meth:`DatasetReader.read`, so chunked code takes either."""
        out = {}
        for f in fields:
            out[f] = self.infos[f[6:]][start:stop] if f.startswith("infos/") else \
                getattr(self, f)[start:stop]
        return out

    def with_rewards(self, rewards: np.ndarray, reward_meta: dict) -> "Dataset":
        """A copy with rewards replaced (observations etc. shared, not copied)."""
        meta = dict(self.meta)
        meta["reward"] = reward_meta
        return Dataset(self.observations, self.actions, np.asarray(rewards, np.float32),
                       self.terminals, self.timeouts, self.next_observations, self.infos, meta,
                       source=self.source, source_format=self.source_format)

    def summary(self) -> dict:
        lens = self.episode_ends - self.episode_starts
        r = self.rewards
        return {
            "episodes": self.num_episodes,
            "steps": len(self),
            "episode_length": {"min": int(lens.min()) if lens.size else 0,
                               "mean": float(lens.mean()) if lens.size else 0.0,
                               "max": int(lens.max()) if lens.size else 0},
            "observation_space": self.meta.get("observation_space") or
            {"type": "box", "shape": [self.obs_dim]},
            "action_space": self.meta.get("action_space") or
            ({"type": "discrete", "n": self.act_dim} if self.discrete
             else {"type": "box", "shape": [self.act_dim]}),
            "reward": {"mean": float(r.mean()) if r.size else 0.0,
                       "std": float(r.std()) if r.size else 0.0,
                       "min": float(r.min()) if r.size else 0.0,
                       "max": float(r.max()) if r.size else 0.0,
                       "episode_return_mean": float(np.add.reduceat(r, self.episode_starts).mean())
                       if r.size else 0.0},
            "terminals": int(self.terminals.sum()),
            "timeouts": int(self.timeouts.sum()),
            "infos": {k: list(v.shape[1:]) for k, v in self.infos.items()},
        }


def evaluation_env_spec(meta: dict | None) -> dict | None:
    """The env to evaluate policies of a dataset in: its ``eval_env_spec``, else -- Minari's
    convention (``MinariDataset.recover_environment(eval_env=True)``) -- its ``env_spec``, with
    that spec's ``max_episode_steps`` as the episode length. None when it records neither."""
    meta = meta or {}
    return meta.get("eval_env_spec") or meta.get("env_spec") or None
