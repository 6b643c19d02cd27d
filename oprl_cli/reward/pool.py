"""Snippet and pair sampling: the candidate pool that queries are chosen from.

A pool is a set of snippets (``length`` consecutive rows inside one episode) and a set of
candidate pairs among them. Scoring a pair then needs no network pass of its own: the reward of
every snippet row is computed once, and a pair's score is array arithmetic on two snippet
returns (see :mod:`oprl_cli.reward.select`).

Sampling (:func:`make_pool`):

* every episode of at least ``length`` steps is cut into consecutive, non-overlapping chunks of
  ``length`` steps, from a random offset in ``[0, len mod length]`` (so chunk edges differ
  between seeds), and no chunk crosses an episode end;
* ``snippets + heldout_snippets`` chunks are drawn without replacement; a random
  ``heldout_snippets`` of them are held out;
* candidate pairs are distinct unordered pairs of candidate snippets drawn uniformly, each
  oriented (which is A) by a coin flip; held-out pairs likewise among held-out snippets only.

So held-out pairs share no snippet, and no state, with any candidate pair: held-out accuracy
measures generalisation to parts of the dataset no label has seen.

``layout="paper"`` (``oprl pool --layout paper``) makes the candidates as the paper's code does,
to measure that choice (PAPER_DIFFERENCES.md, row 7): the ``length``-step chunks that start at
multiples of ``length`` within the first 10 % of the dataset's rows, up to ``snippets`` of them
(a random subset when more fit). The held-out snippets and pairs are exactly those of the
default layout with the same seed and sizes, so held-out accuracies of the two layouts are
measured on the same pairs; candidate chunks that share a row with a held-out snippet are
dropped. The paper's chunks also cross episode ends; oprl's pools never do, so a chunk that
would is dropped too, with a note (on oprl's collected datasets, whose episodes have lengths
that are multiples of 50, none does).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from oprl_cli.errors import FormatError, OprlError
from oprl_cli.formats.common import Provenance, peek_kind
from oprl_cli.formats.dataset import dataset_sha256, read_dataset
from oprl_cli.formats.pool import Pool, read_pool, write_pool
from oprl_cli.formats.sources import resolve_source

DEFAULT_LENGTH = 50
DEFAULT_SNIPPETS = 1000
DEFAULT_PAIRS = 10_000
DEFAULT_HELDOUT = 1000  # held-out pairs
LAYOUTS = ("episodes", "paper")
PAPER_HEAD_FRACTION = 0.1  # the paper's candidates: the first 10 % of rows
# held-out snippets default to half the candidate snippets


@dataclass
class PoolSpec:
    """How to sample a pool (the options of ``oprl pool``).

    length: steps per snippet. snippets: candidate snippets. pairs: candidate pairs among them
    (at most snippets*(snippets-1)/2). heldout: held-out pairs. heldout_snippets: snippets
    reserved for the held-out pairs (default: half of ``snippets``). seed: seed of every draw.
    layout: "episodes" (oprl's: chunks inside episodes from the whole dataset) or "paper" (the
    paper's candidates: aligned chunks of the first 10 % of rows; see the module doc).
    """

    length: int = DEFAULT_LENGTH
    snippets: int = DEFAULT_SNIPPETS
    pairs: int = DEFAULT_PAIRS
    heldout: int = DEFAULT_HELDOUT
    heldout_snippets: int | None = None
    seed: int = 0
    layout: str = "episodes"
    notes: list[str] = field(default_factory=list)  # adjustments made for a small dataset

    def requested(self) -> dict:
        """The sizes asked for (stored in the pool file, so a default pool can be reused); the
        layout only when it is not the default (so older pool files still match)."""
        req = {"length": int(self.length), "snippets": int(self.snippets),
               "pairs": int(self.pairs), "heldout": int(self.heldout),
               "heldout_snippets": None if self.heldout_snippets is None
               else int(self.heldout_snippets), "seed": int(self.seed)}
        if self.layout != "episodes":
            req["layout"] = self.layout
        return req

    def validate(self) -> "PoolSpec":
        for name in ("length", "snippets", "pairs"):
            if getattr(self, name) < 1:
                raise OprlError(f"--{name} must be positive, got {getattr(self, name)}")
        if self.heldout < 0:
            raise OprlError(f"--heldout must be >= 0, got {self.heldout}")
        if self.heldout_snippets is not None and self.heldout_snippets < 0:
            raise OprlError(f"--heldout-snippets must be >= 0, got {self.heldout_snippets}")
        if self.layout not in LAYOUTS:
            raise OprlError(f"--layout must be one of {', '.join(LAYOUTS)}, got "
                            f"'{self.layout}'")
        return self


def chunk_starts(episode_starts: np.ndarray, episode_ends: np.ndarray, length: int,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Starts and episode indices of all non-overlapping ``length``-step chunks, each inside
    one episode, with a random offset per episode."""
    lens = episode_ends - episode_starts
    n_chunks = lens // length
    ok = np.flatnonzero(n_chunks > 0)
    if ok.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    slack = lens[ok] - n_chunks[ok] * length
    offs = rng.integers(0, slack + 1)
    ep = np.repeat(ok, n_chunks[ok])
    # position of each chunk within its episode
    first = np.repeat(np.cumsum(n_chunks[ok]) - n_chunks[ok], n_chunks[ok])
    k = np.arange(ep.shape[0]) - first
    starts = episode_starts[ep] + np.repeat(offs, n_chunks[ok]) + k * length
    return starts.astype(np.int64), ep.astype(np.int64)


def _capped_pairs(n: int, snippets: int, what: str, notes: list[str]) -> int:
    """``n`` pairs, or all the distinct pairs of ``snippets`` when they make fewer (noted)."""
    most = snippets * (snippets - 1) // 2
    if n > most:
        notes.append(f"{snippets} {what} snippets make only {most} distinct pairs: using all "
                     f"of them instead of {n}")
        return most
    return n


def sample_pairs(idx: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` distinct unordered pairs of entries of ``idx`` (random orientation), ``(n, 2)``."""
    S = int(idx.shape[0])
    total = S * (S - 1) // 2
    if n > total:
        raise OprlError(f"cannot draw {n} distinct pairs from {S} snippets (at most {total})")
    if n == 0:
        return np.zeros((0, 2), np.int64)
    if n * 3 >= total:  # dense: enumerate all and choose
        i, j = np.triu_indices(S, 1)
        pick = rng.choice(total, size=n, replace=False)
        lo, hi = i[pick], j[pick]
    else:  # sparse: rejection sampling of unique keys
        keys = np.zeros(0, np.int64)
        while keys.shape[0] < n:
            m = 2 * (n - keys.shape[0]) + 16
            a = rng.integers(0, S, m)
            b = rng.integers(0, S, m)
            keep = a != b
            lo_, hi_ = np.minimum(a, b)[keep], np.maximum(a, b)[keep]
            new = lo_ * S + hi_
            # first occurrences only, in draw order, and not seen before
            _, first = np.unique(new, return_index=True)
            new = new[np.sort(first)]
            new = new[~np.isin(new, keys)]
            keys = np.concatenate([keys, new])
        keys = keys[:n]
        lo, hi = keys // S, keys % S
    flip = rng.random(n) < 0.5
    a = np.where(flip, hi, lo)
    b = np.where(flip, lo, hi)
    return np.stack([idx[a], idx[b]], axis=1).astype(np.int64)


def make_pool(episode_starts: np.ndarray, episode_ends: np.ndarray, spec: PoolSpec,
              dataset: str, dataset_sha256: str) -> Pool:
    """Sample a pool for a dataset with the given episode boundaries (see the module doc).

    For a dataset too small for the requested sizes, the sizes shrink and a line saying so is
    appended to ``spec.notes``; fewer than 4 possible snippets is an error.
    """
    spec.validate()
    if spec.layout == "paper":
        return _paper_pool(episode_starts, episode_ends, spec, dataset, dataset_sha256)
    rng = np.random.default_rng(np.random.SeedSequence([int(spec.seed) & 0xFFFFFFFF, 0x9001]))
    episode_starts = np.asarray(episode_starts, np.int64)
    episode_ends = np.asarray(episode_ends, np.int64)
    T = int(episode_ends[-1]) if episode_ends.size else 0
    starts, eps = chunk_starts(episode_starts, episode_ends, spec.length, rng)
    n_avail = int(starts.shape[0])
    want_c = spec.snippets
    want_h = spec.heldout_snippets if spec.heldout_snippets is not None else \
        (spec.snippets // 2 if spec.heldout else 0)
    if spec.heldout and want_h < 2:
        want_h = 2
    if n_avail < (4 if spec.heldout else 2):
        raise OprlError(f"{dataset}: only {n_avail} snippets of {spec.length} steps fit inside "
                        "its episodes; use a smaller --length")
    if want_c + want_h > n_avail:
        scale = n_avail / (want_c + want_h)
        new_h = max(2, int(want_h * scale)) if want_h else 0
        new_c = n_avail - new_h
        spec.notes.append(f"the dataset holds only {n_avail} non-overlapping {spec.length}-step "
                          f"snippets: using {new_c} candidate and {new_h} held-out snippets "
                          f"instead of {want_c} and {want_h}")
        want_c, want_h = new_c, new_h
    pick = rng.choice(n_avail, size=want_c + want_h, replace=False)
    held = np.zeros(want_c + want_h, bool)
    held[:want_h] = True  # `pick` is already a random order
    order = np.argsort(starts[pick], kind="stable")
    pick, held = pick[order], held[order]
    s_starts, s_eps = starts[pick], eps[pick]
    cand_idx = np.flatnonzero(~held)
    held_idx = np.flatnonzero(held)
    n_pairs = _capped_pairs(spec.pairs, want_c, "candidate", spec.notes)
    n_held = _capped_pairs(spec.heldout, want_h, "held-out", spec.notes)
    pairs = sample_pairs(cand_idx, n_pairs, rng)
    heldout = sample_pairs(held_idx, n_held, rng)
    pool = Pool(dataset=str(dataset), dataset_sha256=dataset_sha256,
                snippet_length=spec.length, starts=s_starts, episodes=s_eps,
                lengths=np.full(s_starts.shape[0], spec.length, np.int64), pairs=pairs,
                heldout=heldout, seed=int(spec.seed), heldout_snippet=held, dataset_steps=T,
                spec=spec.requested())
    pool.check()
    return pool


def _paper_pool(episode_starts, episode_ends, spec: PoolSpec, dataset: str,
                dataset_sha256: str) -> Pool:
    """``layout="paper"``: the default layout's held-out part, the paper's candidates."""
    base_spec = replace(spec, layout="episodes", notes=[])
    base = make_pool(episode_starts, episode_ends, base_spec, dataset, dataset_sha256)
    spec.notes.extend(n for n in base_spec.notes if "held-out" in n)
    L = int(spec.length)
    ep_ends = np.asarray(episode_ends, np.int64)
    T = int(base.dataset_steps)
    head = int(T * PAPER_HEAD_FRACTION)
    starts = np.arange(0, head - L + 1, L, dtype=np.int64)
    eps = np.searchsorted(ep_ends, starts, side="right")
    inside = (eps < ep_ends.size) & (starts + L <= ep_ends[np.minimum(eps, ep_ends.size - 1)])
    if (~inside).any():
        spec.notes.append(f"{int((~inside).sum())} of the {starts.size} aligned {L}-step chunks "
                          f"of the first {head} rows cross an episode end: left out (the "
                          "paper's code uses them; oprl's pools never do)")
    h = base.heldout_snippet
    h_starts = base.starts[h]
    # a chunk [c, c+L) shares a row with a held-out snippet [s, s+L) iff |c - s| < L
    hs = np.sort(h_starts)
    j = np.searchsorted(hs, starts)
    near = np.zeros(starts.size, bool)
    for k in (j - 1, j):
        ok = (k >= 0) & (k < hs.size)
        near[ok] |= np.abs(starts[ok] - hs[k[ok]]) < L
    if near.any():
        spec.notes.append(f"{int((near & inside).sum())} aligned chunks share rows with "
                          "held-out snippets: left out")
    keep = inside & ~near
    starts, eps = starts[keep], eps[keep]
    if starts.size < 2:
        raise OprlError(f"{dataset}: only {starts.size} aligned {L}-step chunks in the first "
                        f"{head} rows; --layout paper needs a larger dataset or a smaller "
                        "--length")
    rng = np.random.default_rng(np.random.SeedSequence([int(spec.seed) & 0xFFFFFFFF, 0x9002]))
    if starts.size > spec.snippets:
        pick = np.sort(rng.choice(starts.size, size=spec.snippets, replace=False))
        starts, eps = starts[pick], eps[pick]
    elif starts.size < spec.snippets:
        spec.notes.append(f"--layout paper: {starts.size} candidate chunks in the first {head} "
                          f"rows, instead of {spec.snippets}")
    n_c = int(starts.size)
    n_pairs = spec.pairs
    if n_pairs > n_c * (n_c - 1) // 2:
        n_pairs = n_c * (n_c - 1) // 2
        spec.notes.append(f"{n_c} candidate snippets make only {n_pairs} distinct pairs: "
                          f"using all of them instead of {spec.pairs}")
    all_starts = np.concatenate([starts, h_starts])
    all_eps = np.concatenate([eps, base.episodes[h]])
    held = np.concatenate([np.zeros(n_c, bool), np.ones(h_starts.size, bool)])
    order = np.argsort(all_starts, kind="stable")
    where = np.empty_like(order)
    where[order] = np.arange(order.size)
    pairs = sample_pairs(where[:n_c], n_pairs, rng)
    # the default layout's held-out pairs, re-indexed into this pool's snippets
    h_new = where[n_c:]
    h_old = np.flatnonzero(h)
    remap = np.full(base.num_snippets, -1, np.int64)
    remap[h_old] = h_new
    pool = Pool(dataset=str(dataset), dataset_sha256=dataset_sha256, snippet_length=L,
                starts=all_starts[order], episodes=all_eps[order],
                lengths=np.full(order.size, L, np.int64), pairs=pairs,
                heldout=remap[base.heldout], seed=int(spec.seed),
                heldout_snippet=held[order], dataset_steps=T, spec=spec.requested())
    pool.check()
    return pool


def pool_for_dataset(ds, spec: PoolSpec, dataset: str, dataset_sha256: str) -> Pool:
    """:func:`make_pool` for a :class:`~oprl_cli.formats.dataset.Dataset`."""
    return make_pool(ds.episode_starts, ds.episode_ends, spec, dataset, dataset_sha256)


# ---- rows and keys -------------------------------------------------------------------------------

def snippet_rows(starts: np.ndarray, length: int) -> np.ndarray:
    """``(n, length)`` absolute rows of snippets starting at ``starts``."""
    return np.asarray(starts, np.int64)[:, None] + np.arange(int(length), dtype=np.int64)


def pair_keys(start_a: np.ndarray, start_b: np.ndarray) -> np.ndarray:
    """One int64 per unordered pair of snippet starts (the order of A and B does not matter)."""
    a = np.asarray(start_a, np.int64)
    b = np.asarray(start_b, np.int64)
    return np.minimum(a, b) * (1 << 31) + np.maximum(a, b)


def labelled_pairs(pool: Pool, labels) -> np.ndarray:
    """Boolean ``(P,)``: candidate pairs that ``labels`` already answered (or skipped), found by
    their rows, in either order, whatever pool the labels came from."""
    if labels is None or len(labels) == 0:
        return np.zeros(pool.num_pairs, bool)
    same_len = labels.length == pool.snippet_length
    lk = pair_keys(labels.start_a[same_len], labels.start_b[same_len])
    sa, sb, _ = pool.pair_rows()
    return np.isin(pair_keys(sa, sb), lk)


def check_labels_for_pool(pool: Pool, labels, labels_path: str | None) -> None:
    if labels.dataset_sha256 != pool.dataset_sha256:
        raise FormatError(labels_path, f"labels are for another dataset ({labels.dataset}, "
                          f"SHA-256 {labels.dataset_sha256[:12]}...) than the pool's "
                          f"({pool.dataset}, {pool.dataset_sha256[:12]}...)",
                          "pass labels made on the pool's dataset")


def check_pool_dataset(pool: Pool, ds, where: str | None = None) -> None:
    """The pool's snippets fit ``ds``: row count and episode boundaries."""
    where = where or pool.source or None
    T = len(ds)
    if pool.dataset_steps >= 0 and pool.dataset_steps != T:
        raise FormatError(where, f"pool was made for a dataset of {pool.dataset_steps} rows, "
                          f"{pool.dataset} has {T}", "re-create the pool with `oprl pool`")
    if pool.num_snippets == 0:
        return
    ends = pool.starts + pool.lengths
    if ends.max() > T:
        raise FormatError(where, "a snippet ends past the dataset's last row",
                          "re-create the pool with `oprl pool`")
    ep_ends = ds.episode_ends
    ep = np.searchsorted(ep_ends, pool.starts, side="right")
    if (ep != pool.episodes).any() or (ends > ep_ends[np.minimum(ep, ep_ends.size - 1)]).any():
        raise FormatError(where, "snippets do not match the dataset's episodes (a snippet "
                          "crosses an episode end)", "re-create the pool with `oprl pool`")


# ---- finding datasets --------------------------------------------------------------------------

def locate_dataset(ref: str, sha256: str | None, near: str | os.PathLike | None = None) -> str:
    """Path of the dataset a pool/queries/labels file refers to.

    Tries ``ref`` as given (path or Minari id), then relative to the folder of ``near`` (the
    referring file), then its basename there. With ``sha256``, a candidate must match it.
    """
    cands = [ref]
    if near is not None and not os.path.isabs(ref):
        d = Path(near).resolve().parent
        cands += [str(d / ref), str(d / Path(ref).name)]
    mismatch = None
    for c in dict.fromkeys(cands):
        try:
            resolve_source(c)
        except FormatError:
            continue
        if sha256 is None or dataset_sha256(c) == sha256:
            return c
        mismatch = c
    if mismatch is not None:
        raise FormatError(mismatch, "this dataset has changed since "
                          f"{near or 'the file referring to it'} was made (SHA-256 mismatch)",
                          "re-create the pool/queries/labels from the current dataset")
    raise FormatError(ref, f"dataset not found (referred to by {near})" if near else
                      "dataset not found", "run from the folder the dataset path is relative "
                      "to, or keep the dataset beside the file")


def load_dataset_checked(ref: str, sha256: str, near=None):
    """Read the dataset a file refers to, checking its SHA-256."""
    path = locate_dataset(ref, sha256, near)
    return read_dataset(path), path


# ---- a pool from whatever the user passed ------------------------------------------------------

def input_kind(path: str) -> str:
    """'pool' or 'dataset' for a command input that may be either (detected by file kind)."""
    p = Path(path)
    if not p.is_file():
        return "dataset"  # a Minari folder or id (resolve_source reports bad ones)
    kind = peek_kind(p)
    if kind == "pool":
        return "pool"
    if kind in (None, "dataset"):
        return "dataset"
    raise FormatError(p, f"is an oprl '{kind}' file", "pass a pool (`oprl pool`) or a dataset")


def default_pool_path(dataset_path: str) -> Path:
    """Where the default pool of a dataset lives: beside it, ``<stem>.pool.h5``."""
    p = Path(dataset_path)
    if not p.exists():  # a Minari id: use the current folder
        p = Path.cwd() / p.name
    stem = p.name
    for suf in (".h5", ".hdf5"):
        if stem.endswith(suf):
            stem = stem[: -len(suf)]
    return p.parent / f"{stem}.pool.h5"


def default_pool(dataset_path: str, ds, spec: PoolSpec | None = None):
    """The default pool of a dataset: reused when ``<stem>.pool.h5`` beside it matches
    (same dataset SHA-256, sizes and seed), made and written otherwise.

    Returns ``(pool, path, made)``.
    """
    spec = spec or PoolSpec()
    sha = dataset_sha256(dataset_path)
    first = default_pool_path(dataset_path)
    path, i = first, 1
    while path.exists():  # reuse the first matching default pool, else take the next free name
        try:
            old = read_pool(path)
        except FormatError:
            old = None
        if old is not None and old.dataset_sha256 == sha and old.spec == spec.requested():
            return old, path, False
        i += 1
        path = first.with_name(first.name[: -len(".pool.h5")] + f".pool-{i}.h5")
    pool = pool_for_dataset(ds, spec, dataset_path, sha)
    write_pool(pool, path, Provenance.make([dataset_path], seed=spec.seed))
    return pool, path, True


def open_pool_input(src: str, spec: PoolSpec | None = None):
    """A command input that is a pool or a dataset -> ``(pool, pool_path, ds, ds_path, made)``.

    A pool: read it and the dataset it refers to (checking SHA-256 and episode boundaries).
    A dataset: its default pool (:func:`default_pool`), reused or made beside it.
    """
    if input_kind(src) == "pool":
        pool = read_pool(src)
        ds, ds_path = load_dataset_checked(pool.dataset, pool.dataset_sha256, near=src)
        check_pool_dataset(pool, ds, src)
        return pool, Path(src), ds, ds_path, False
    ds = read_dataset(src)
    pool, path, made = default_pool(src, ds, spec)
    return pool, path, ds, src, made
