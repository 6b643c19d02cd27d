"""The `pool` kind: candidate snippets of a dataset and the pairs of them one may ask about.

A pool refers to its dataset by path and SHA-256 and stores only row indices, never
observations. Snippets are ``lengths[i]`` consecutive rows starting at ``starts[i]`` that stay
inside episode ``episodes[i]``. ``pairs`` index the candidate snippets; ``heldout`` pairs index
a separate set of held-out snippets (no snippet is in both), used only to measure accuracy.
See ``formats/pool.md``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from oprl_cli.errors import FormatError
from oprl_cli.formats.common import (Provenance, create_h5, json_attr, open_kind, read_array,
                                     sha256_file, str_attr)
from oprl_cli.formats.schema import Attr, Field, Schema

SCHEMA = Schema(
    kind="pool",
    version=1,
    fields=(
        Field("starts", "int64", "(S,)", "absolute row (flat dataset) of each snippet's first "
              "step"),
        Field("episodes", "int64", "(S,)", "episode index of each snippet (0-based, in dataset "
              "order)"),
        Field("lengths", "int64", "(S,)", "number of steps of each snippet (all equal to "
              "`snippet_length`)"),
        Field("heldout_snippet", "bool", "(S,)", "the snippet is held out: only `heldout` pairs "
              "use it"),
        Field("pairs", "int64", "(P, 2)", "candidate pairs (A, B) as indices into the snippets; "
              "both snippets are candidates, A != B, no pair twice in either order"),
        Field("heldout", "int64", "(H, 2)", "held-out pairs for measuring accuracy, as indices "
              "into the held-out snippets only"),
    ),
    attrs=(
        Attr("dataset", "str", "the dataset's path or Minari id, as given"),
        Attr("dataset_sha256", "str", "SHA-256 of the dataset's data file "
             "(`formats.dataset.dataset_sha256`)"),
        Attr("dataset_steps", "int", "number of rows of the dataset"),
        Attr("snippet_length", "int", "steps per snippet"),
        Attr("spec", "json", "the sizes asked for: `length`, `snippets`, `pairs`, `heldout`, "
             "`heldout_snippets`, `seed` (a small dataset may give fewer), and `layout` when "
             "it is not `episodes`", required=False),
    ),
)


@dataclass
class Pool:
    dataset: str  # dataset path/id as given
    dataset_sha256: str
    snippet_length: int
    starts: np.ndarray  # (S,) int64 absolute row of each snippet's first step
    episodes: np.ndarray  # (S,) int64 episode of each snippet
    lengths: np.ndarray  # (S,) int64 (== snippet_length)
    pairs: np.ndarray  # (P, 2) int64 candidate pairs (indices into snippets)
    heldout: np.ndarray  # (H, 2) int64 held-out pairs, on held-out snippets only
    seed: int = -1
    heldout_snippet: np.ndarray | None = None  # (S,) bool; None -> derived from `heldout`
    dataset_steps: int = -1
    spec: dict = field(default_factory=dict)  # sizes asked for (PoolSpec.requested())
    source: str = ""  # the pool file it was read from
    sha256: str = ""  # that file's SHA-256 (set by read_pool / write_pool)

    def __post_init__(self):
        self.starts = np.asarray(self.starts, np.int64).reshape(-1)
        self.episodes = np.asarray(self.episodes, np.int64).reshape(-1)
        self.lengths = np.asarray(self.lengths, np.int64).reshape(-1)
        self.pairs = np.asarray(self.pairs, np.int64).reshape(-1, 2)
        self.heldout = np.asarray(self.heldout, np.int64).reshape(-1, 2)
        if self.heldout_snippet is None:
            h = np.zeros(self.starts.shape[0], bool)
            h[self.heldout.reshape(-1)] = True
            self.heldout_snippet = h
        self.heldout_snippet = np.asarray(self.heldout_snippet, bool).reshape(-1)

    @property
    def num_snippets(self) -> int:
        return int(self.starts.shape[0])

    @property
    def num_pairs(self) -> int:
        return int(self.pairs.shape[0])

    def pair_rows(self, idx: np.ndarray | None = None, heldout: bool = False):
        """(start_a, start_b, length) of candidate pairs ``idx`` (all when None)."""
        pr = self.heldout if heldout else self.pairs
        if idx is not None:
            pr = pr[np.asarray(idx, np.int64)]
        return (self.starts[pr[:, 0]], self.starts[pr[:, 1]], self.lengths[pr[:, 0]])

    def check(self, path: str | None = None) -> None:
        """Structural invariants; FormatError naming ``path`` on the first violation."""
        where = path or self.source or None
        S = self.num_snippets

        def bad(problem):
            raise FormatError(where, problem, "re-create the pool with `oprl pool`")

        if not (self.episodes.shape[0] == self.lengths.shape[0] == S ==
                self.heldout_snippet.shape[0]):
            bad("starts, episodes, lengths and heldout_snippet differ in length")
        if S and (self.lengths.min() < 1 or (self.lengths != self.snippet_length).any()):
            bad(f"snippet lengths must all equal snippet_length={self.snippet_length}")
        if S and self.starts.min() < 0:
            bad("negative snippet start")
        if self.dataset_steps >= 0 and S and (self.starts + self.lengths).max() > \
                self.dataset_steps:
            bad(f"a snippet ends past the dataset's {self.dataset_steps} rows")
        for name, pr, held in (("pairs", self.pairs, False), ("heldout", self.heldout, True)):
            if pr.size == 0:
                continue
            if pr.min() < 0 or pr.max() >= S:
                bad(f"'{name}' indexes snippets outside 0..{S - 1}")
            if (pr[:, 0] == pr[:, 1]).any():
                bad(f"'{name}' pairs a snippet with itself")
            if (self.heldout_snippet[pr] != held).any():
                bad(f"'{name}' uses {'candidate' if held else 'held-out'} snippets")
        if self.pairs.size:
            lo = self.pairs.min(1)
            hi = self.pairs.max(1)
            if np.unique(lo * S + hi).shape[0] != self.pairs.shape[0]:
                bad("'pairs' holds the same pair twice")


def write_pool(pool: Pool, path: str | os.PathLike, prov: Provenance) -> Path:
    """Write ``pool`` atomically; returns the path (and sets ``pool.sha256``/``source``)."""
    pool.check(str(path))
    attrs = {"dataset": str(pool.dataset), "dataset_sha256": pool.dataset_sha256,
             "dataset_steps": int(pool.dataset_steps), "snippet_length": int(pool.snippet_length),
             "spec": pool.spec}
    with create_h5(path, SCHEMA, prov, attrs) as h5:
        h5.create_dataset("starts", data=pool.starts.astype(np.int64))
        h5.create_dataset("episodes", data=pool.episodes.astype(np.int64))
        h5.create_dataset("lengths", data=pool.lengths.astype(np.int64))
        h5.create_dataset("heldout_snippet", data=pool.heldout_snippet.astype(bool))
        h5.create_dataset("pairs", data=pool.pairs.astype(np.int64).reshape(-1, 2))
        h5.create_dataset("heldout", data=pool.heldout.astype(np.int64).reshape(-1, 2))
    pool.source = str(path)
    pool.sha256 = sha256_file(path)
    return Path(path)


def read_pool(path: str | os.PathLike) -> Pool:
    """Read and validate a pool file (FormatError on a wrong kind, missing field, bad index)."""
    p = str(path)
    with open_kind(path, SCHEMA) as (h5, _):
        pool = Pool(
            dataset=str_attr(h5, "dataset"),
            dataset_sha256=str_attr(h5, "dataset_sha256"),
            snippet_length=int(h5.attrs["snippet_length"]),
            starts=read_array(h5, "starts", p, np.int64),
            episodes=read_array(h5, "episodes", p, np.int64),
            lengths=read_array(h5, "lengths", p, np.int64),
            pairs=read_array(h5, "pairs", p, np.int64),
            heldout=read_array(h5, "heldout", p, np.int64),
            heldout_snippet=read_array(h5, "heldout_snippet", p, bool),
            seed=int(h5.attrs["seed"]),
            dataset_steps=int(h5.attrs["dataset_steps"]),
            spec=json_attr(h5, "spec", {}) or {},
            source=p,
        )
    pool.check(p)
    pool.sha256 = sha256_file(path)
    return pool
