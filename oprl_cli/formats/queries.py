"""The `queries` kind: snippet pairs chosen to be asked about, best first.

Each query names its two snippets by absolute dataset rows (so a teacher needs only the dataset)
and by its index into the pool's candidate pairs (so the loop can exclude it next time).
See ``formats/queries.md``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from oprl_cli.errors import FormatError
from oprl_cli.formats.common import (Provenance, create_h5, json_attr, open_kind, read_array,
                                     str_attr)
from oprl_cli.formats.schema import Attr, Field, Schema

#: how ``search.tie_break`` may read (``oprl query --tie-break``)
TIE_BREAKS = ("soft", "random", "first")

SCHEMA = Schema(
    kind="queries",
    version=1,
    fields=(
        Field("pair_index", "int64", "(K,)", "index of the query into the pool's `pairs`"),
        Field("start_a", "int64", "(K,)", "absolute dataset row of snippet A's first step"),
        Field("start_b", "int64", "(K,)", "absolute dataset row of snippet B's first step"),
        Field("length", "int64", "(K,)", "steps per snippet"),
        Field("score", "float32", "(K,)", "acquisition score (disagreement, information gain or "
              "entropy in nats, soft disagreement; for `random`, the uniform random key that "
              "ranked the pair)"),
    ),
    attrs=(
        Attr("pool", "str", "path of the pool the queries were chosen from"),
        Attr("pool_sha256", "str", "SHA-256 of that pool file"),
        Attr("dataset", "str", "the dataset's path or Minari id"),
        Attr("dataset_sha256", "str", "SHA-256 of the dataset's data file"),
        Attr("acquisition", "str", "acquisition actually used: a name of `oprl query --acq` "
             "(`oprl query --help` lists the built-in ones) or a plugin's "
             "(`oprl.acquisitions` entry point)"),
        Attr("requested_acquisition", "str", "acquisition asked for (differs from `acquisition` "
             "when a first round without labels fell back to `random`)"),
        Attr("model", "str", "reward model used for scoring (path, `fitted from <labels>`, or "
             "empty when none)"),
        Attr("search", "json", "how the search went: `candidates` (pairs not yet labelled), "
             "`scored` (pairs scored before the budget ran out), `budget_s`, `seconds`, `beta`, "
             "`samples` (posterior samples), `labels` (labels file used or null), and the ties: "
             "`tie_break` (soft, random or first), `top_score`, `top_ties` (scored pairs sharing "
             "the top score), `top_ties_after` (of those, pairs the tie-break could not tell "
             "apart: 1 when its secondary score separates them; random and first pick "
             "arbitrarily, so the same as `top_ties`), `cut_ties` (pairs sharing the score of "
             "the last query chosen)"),
    ),
)


@dataclass
class Queries:
    pool: str
    pool_sha256: str
    dataset: str
    dataset_sha256: str
    pair_index: np.ndarray  # (K,) int64 into pool.pairs
    start_a: np.ndarray  # (K,) int64 absolute rows
    start_b: np.ndarray
    length: np.ndarray
    score: np.ndarray  # (K,) float32
    acquisition: str
    model: str | None
    requested_acquisition: str = ""
    search: dict = field(default_factory=dict)
    source: str = ""

    def __post_init__(self):
        for k in ("pair_index", "start_a", "start_b", "length"):
            setattr(self, k, np.asarray(getattr(self, k), np.int64).reshape(-1))
        self.score = np.asarray(self.score, np.float32).reshape(-1)
        if not self.requested_acquisition:
            self.requested_acquisition = self.acquisition

    def __len__(self) -> int:
        return int(self.pair_index.shape[0])

    def check(self, path: str | None = None) -> None:
        where = path or self.source or None
        K = len(self)
        for k in ("start_a", "start_b", "length", "score"):
            if getattr(self, k).shape[0] != K:
                raise FormatError(where, f"'{k}' has a different length from 'pair_index'",
                                  "re-create the queries with `oprl query`")
        if K and (self.length.min() < 1 or min(self.start_a.min(), self.start_b.min()) < 0):
            raise FormatError(where, "negative start or non-positive length",
                              "re-create the queries with `oprl query`")
        # the names themselves are the reward domain's (its registry checks them where an
        # acquisition is run); a file only has to name one
        for name in ("acquisition", "requested_acquisition"):
            if not getattr(self, name).strip():
                raise FormatError(where, f"names no {name}",
                                  "re-create the queries with `oprl query`")


def write_queries(q: Queries, path: str | os.PathLike, prov: Provenance) -> Path:
    q.check(str(path))
    attrs = {"pool": str(q.pool), "pool_sha256": q.pool_sha256, "dataset": str(q.dataset),
             "dataset_sha256": q.dataset_sha256, "acquisition": q.acquisition,
             "requested_acquisition": q.requested_acquisition, "model": q.model or "",
             "search": q.search}
    with create_h5(path, SCHEMA, prov, attrs) as h5:
        for k in ("pair_index", "start_a", "start_b", "length"):
            h5.create_dataset(k, data=getattr(q, k).astype(np.int64))
        h5.create_dataset("score", data=q.score.astype(np.float32))
    q.source = str(path)
    return Path(path)


def read_queries(path: str | os.PathLike) -> Queries:
    p = str(path)
    with open_kind(path, SCHEMA) as (h5, _):
        q = Queries(
            pool=str_attr(h5, "pool"), pool_sha256=str_attr(h5, "pool_sha256"),
            dataset=str_attr(h5, "dataset"), dataset_sha256=str_attr(h5, "dataset_sha256"),
            pair_index=read_array(h5, "pair_index", p, np.int64),
            start_a=read_array(h5, "start_a", p, np.int64),
            start_b=read_array(h5, "start_b", p, np.int64),
            length=read_array(h5, "length", p, np.int64),
            score=read_array(h5, "score", p, np.float32),
            acquisition=str_attr(h5, "acquisition"),
            requested_acquisition=str_attr(h5, "requested_acquisition"),
            model=str_attr(h5, "model") or None,
            search=json_attr(h5, "search", {}) or {},
            source=p,
        )
    q.check(p)
    return q
