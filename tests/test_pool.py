"""Pool sampling invariants, the `pool` file kind, and `oprl pool`."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from oprl_cli.errors import FormatError, OprlError
from oprl_cli.formats.common import Provenance
from oprl_cli.formats.dataset import dataset_sha256
from oprl_cli.formats.pool import Pool, read_pool, write_pool
from oprl_cli.reward.pool import (PoolSpec, chunk_starts, labelled_pairs, pair_keys,
                                  pool_for_dataset, sample_pairs)
from reward_helpers import synthetic_dataset, write_synthetic


@pytest.fixture(scope="module")
def ds():
    return synthetic_dataset(n_episodes=60, mean_len=300, seed=1)


def _pool(ds, **kw):
    spec = PoolSpec(**{"snippets": 100, "pairs": 1500, "heldout": 300, "seed": 0, **kw})
    return pool_for_dataset(ds, spec, "mem.h5", "f" * 64), spec


def test_snippets_stay_inside_episodes_and_never_overlap(ds):
    pool, _ = _pool(ds, length=37)
    ends = ds.episode_ends
    ep = np.searchsorted(ends, pool.starts, side="right")
    np.testing.assert_array_equal(ep, pool.episodes)
    assert (pool.starts >= ds.episode_starts[ep]).all()
    assert (pool.starts + pool.lengths <= ends[ep]).all()  # never crosses an episode end
    assert (pool.lengths == 37).all()
    assert (np.diff(pool.starts) >= 37).all()  # sorted, non-overlapping
    # short episodes (10, 30, 49 steps) hold no 50-step snippet
    pool50, _ = _pool(ds)
    assert not np.isin(pool50.episodes, [0, 1, 2]).any()


def test_heldout_pairs_use_their_own_snippets(ds):
    pool, _ = _pool(ds)
    held = pool.heldout_snippet
    assert held.sum() == 50 and (~held).sum() == 100
    assert not held[pool.pairs].any() and held[pool.heldout].all()
    assert pool.num_pairs == 1500 and len(pool.heldout) == 300
    k = pair_keys(pool.starts[pool.pairs[:, 0]], pool.starts[pool.pairs[:, 1]])
    assert np.unique(k).shape[0] == pool.num_pairs  # no pair twice, in either order
    assert (pool.pairs[:, 0] != pool.pairs[:, 1]).all()
    # orientation is random: A is the earlier snippet about half the time
    frac = (pool.pairs[:, 0] < pool.pairs[:, 1]).mean()
    assert 0.4 < frac < 0.6


def test_same_seed_same_pool_other_seed_other_pool(ds):
    a, _ = _pool(ds, seed=4)
    b, _ = _pool(ds, seed=4)
    c, _ = _pool(ds, seed=5)
    np.testing.assert_array_equal(a.starts, b.starts)
    np.testing.assert_array_equal(a.pairs, b.pairs)
    assert not np.array_equal(a.starts, c.starts)


def test_small_dataset_shrinks_with_a_note_and_tiny_one_fails(ds):
    pool, spec = _pool(ds, snippets=5000, pairs=10**6)
    assert spec.notes and pool.num_snippets <= 60 * 330 // 50
    n_c = int((~pool.heldout_snippet).sum())
    assert pool.num_pairs == n_c * (n_c - 1) // 2
    with pytest.raises(OprlError, match="smaller --length"):
        _pool(ds, length=10_000)


def test_paper_layout_keeps_the_heldout_pairs_and_takes_aligned_head_chunks():
    """--layout paper: candidates are the aligned chunks of the first 10 % of rows that stay
    inside an episode and share no row with a held-out snippet; the held-out pairs are those of
    the default layout, row for row, so the two layouts' accuracies are comparable."""
    ds = synthetic_dataset(n_episodes=300, mean_len=300, seed=2)
    base, _ = _pool(ds, snippets=600, heldout_snippets=300)
    paper, spec = _pool(ds, snippets=600, heldout_snippets=300, layout="paper")
    for x, y in zip(base.pair_rows(heldout=True), paper.pair_rows(heldout=True)):
        np.testing.assert_array_equal(x, y)
    assert paper.spec["layout"] == "paper" and "layout" not in base.spec
    cand = paper.starts[~paper.heldout_snippet]
    T = int(ds.episode_ends[-1])
    head = int(0.1 * T)
    assert (cand % 50 == 0).all() and (cand + 50 <= head).all()
    ep = np.searchsorted(ds.episode_ends, cand, side="right")
    assert (cand + 50 <= ds.episode_ends[ep]).all()  # never across an episode end
    held = paper.starts[paper.heldout_snippet]
    assert (np.abs(cand[:, None] - held[None, :]) >= 50).all()  # no shared row
    # every aligned head chunk that is inside an episode and clear of held-out rows is there
    allc = np.arange(0, head - 49, 50)
    e = np.searchsorted(ds.episode_ends, allc, side="right")
    ok = (allc + 50 <= ds.episode_ends[e]) & (np.abs(allc[:, None] - held[None, :]) >= 50).all(1)
    np.testing.assert_array_equal(np.sort(cand), allc[ok])
    assert 20 < ok.sum() < 600 and any("cross an episode end" in n for n in spec.notes)
    assert any("share rows with held-out" in n for n in spec.notes)
    assert paper.num_pairs == 1500 and not paper.heldout_snippet[paper.pairs].any()
    # the same seed gives the same pool; a cap of --snippets takes a subset
    again, _ = _pool(ds, snippets=600, heldout_snippets=300, layout="paper")
    np.testing.assert_array_equal(again.starts, paper.starts)
    np.testing.assert_array_equal(again.pairs, paper.pairs)
    few, _ = _pool(ds, snippets=10, pairs=40, heldout_snippets=300, layout="paper")
    fc = few.starts[~few.heldout_snippet]
    fh = few.starts[few.heldout_snippet]
    ok_few = ((allc + 50 <= ds.episode_ends[e])
              & (np.abs(allc[:, None] - fh[None, :]) >= 50).all(1))
    assert fc.size == 10 and np.isin(fc, allc[ok_few]).all()
    with pytest.raises(OprlError, match="--layout"):
        _pool(ds, layout="d4rl")


def test_sample_pairs_dense_and_sparse_are_distinct():
    rng = np.random.default_rng(0)
    idx = np.arange(10, 30)
    for n in (5, 150, 190):  # sparse path, dense path, all pairs
        p = sample_pairs(idx, n, rng)
        assert p.shape == (n, 2) and np.isin(p, idx).all()
        assert np.unique(np.sort(p, 1), axis=0).shape[0] == n
    with pytest.raises(OprlError):
        sample_pairs(idx, 191, rng)


def test_chunk_offsets_vary_with_the_seed():
    s = np.array([0, 120]), np.array([120, 260])
    a, _ = chunk_starts(*s, 50, np.random.default_rng(0))
    assert ((a[:2] - 0) % 50 == a[0] % 50).all() and a[0] <= 20
    offs = {int(chunk_starts(*s, 50, np.random.default_rng(k))[0][0]) for k in range(20)}
    assert len(offs) > 3


def test_labelled_pairs_match_rows_in_either_order(ds):
    pool, _ = _pool(ds)
    from oprl_cli.formats.labels import Labels

    sa, sb, ln = pool.pair_rows([3, 9])
    lab = Labels("mem.h5", "f" * 64, None, [sb[0], sa[1]], [sa[0], sb[1]], ln, [-1, -1],
                 [0, 1], ["t", "t"], [0.0, 0.0])
    m = labelled_pairs(pool, lab)
    assert m.sum() == 2 and m[3] and m[9]


# ---- file kind ---------------------------------------------------------------------------------

def test_pool_file_round_trip(tmp_path, ds):
    pool, _ = _pool(ds)
    p = write_pool(pool, tmp_path / "p.h5", Provenance.make([], seed=0))
    back = read_pool(p)
    for k in ("starts", "episodes", "lengths", "pairs", "heldout", "heldout_snippet"):
        np.testing.assert_array_equal(getattr(back, k), getattr(pool, k))
    assert back.dataset == "mem.h5" and back.dataset_sha256 == "f" * 64
    assert back.snippet_length == 50 and back.seed == 0 and back.spec == pool.spec
    assert back.sha256 and back.dataset_steps == len(ds)


def test_pool_file_rejections(tmp_path, ds):
    pool, _ = _pool(ds)
    p = write_pool(pool, tmp_path / "p.h5", Provenance.make([], seed=0))
    # wrong kind
    d = write_synthetic(tmp_path / "d.h5")
    with pytest.raises(FormatError, match="not a 'pool' file"):
        read_pool(d)
    # missing field
    bad = tmp_path / "missing.h5"
    bad.write_bytes(p.read_bytes())
    with h5py.File(bad, "a") as h5:
        del h5["heldout"]
    with pytest.raises(FormatError, match="missing dataset 'heldout'"):
        read_pool(bad)
    # index out of range
    bad2 = tmp_path / "range.h5"
    bad2.write_bytes(p.read_bytes())
    with h5py.File(bad2, "a") as h5:
        h5["pairs"][0, 0] = 10**6
    with pytest.raises(FormatError, match="outside"):
        read_pool(bad2)
    # a pool pairing a snippet with itself cannot be written
    pool2 = Pool(**{**{k: getattr(pool, k) for k in ("dataset", "dataset_sha256",
                                                     "snippet_length", "starts", "episodes",
                                                     "lengths", "heldout")},
                    "pairs": np.array([[1, 1]])})
    with pytest.raises(FormatError, match="itself"):
        write_pool(pool2, tmp_path / "x.h5", Provenance.make([]))
    assert not (tmp_path / "x.h5").exists()


# ---- command -----------------------------------------------------------------------------------

def test_pool_command(cli, tmp_path):
    d = write_synthetic(tmp_path / "data.h5", n_episodes=40, mean_len=250)
    r = cli("pool", d, "--snippets", "80", "--pairs", "900", "--heldout", "100", "--seed", "3")
    assert r.code == 0, r.err
    out = tmp_path / "data.pool.h5"
    assert r.out.strip() == str(out)
    pool = read_pool(out)
    assert pool.dataset == str(d) and pool.dataset_sha256 == dataset_sha256(d)
    assert pool.num_pairs == 900 and pool.seed == 3
    # never overwrites: the second run gets a new name; -o existing needs --force
    r2 = cli("pool", d, "--snippets", "80", "--pairs", "900", "--seed", "3")
    assert r2.code == 0 and r2.out.strip().endswith("data.pool-2.h5")
    r3 = cli("pool", d, "-o", out)
    assert r3.code == 2 and len(r3.err.strip().splitlines()) == 1 and "--force" in r3.err
    # stdin input, --json
    r4 = cli("pool", "--json", "-o", tmp_path / "j.h5", "--snippets", "20", "--pairs", "50",
             input=f"{d}\n")
    assert r4.code == 0 and '"pairs": 50' in r4.out


def test_pool_command_bad_input(cli, tmp_path):
    d = write_synthetic(tmp_path / "data.h5", n_episodes=10, mean_len=100)
    for args, what in (((tmp_path / "nope.h5",), "no such file"),
                       ((d, "--length", "0"), "--length"),
                       ((d, "--length", "5000"), "smaller --length"),
                       ((d, "--layout", "d4rl"), "--layout must be one of")):
        r = cli("pool", *args)
        assert r.code == 2, (args, r.err)
        assert len(r.err.strip().splitlines()) == 1 and what in r.err
