"""`oprl query`: inputs (pool or dataset), labels, models, bad input; the `queries` kind."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from oprl_cli.errors import FormatError
from oprl_cli.formats.common import Provenance
from oprl_cli.formats.labels import Labels, read_labels, write_labels
from oprl_cli.formats.pool import read_pool
from oprl_cli.formats.queries import Queries, read_queries, write_queries
from reward_helpers import write_synthetic


@pytest.fixture
def setup(cli, tmp_path):
    d = write_synthetic(tmp_path / "data.h5", n_episodes=30, mean_len=200)
    r = cli("pool", d, "--snippets", "60", "--pairs", "600", "--heldout", "60")
    assert r.code == 0, r.err
    return d, r.out.strip()


def _one_line(r):
    return r.code == 2 and len(r.err.strip().splitlines()) == 1


def test_first_round_without_labels_is_random(cli, setup):
    d, pool = setup
    r = cli("query", pool, "--acq", "ensem-info", "-n", "5")
    assert r.code == 0, r.err
    assert "no labels yet" in r.err and "random" in r.err
    q = read_queries(r.out.strip())
    assert len(q) == 5 and q.acquisition == "random" and q.requested_acquisition == "ensem-info"
    p = read_pool(pool)
    sa, sb, ln = p.pair_rows(q.pair_index)
    np.testing.assert_array_equal(q.start_a, sa)
    np.testing.assert_array_equal(q.start_b, sb)
    assert q.pool == pool and q.pool_sha256 == p.sha256
    assert q.dataset_sha256 == p.dataset_sha256
    assert len(set(p.pairs[q.pair_index].ravel().tolist())) == 10


def test_dataset_input_makes_and_reuses_a_default_pool(cli, setup, tmp_path):
    d, _ = setup
    r = cli("query", "--acq", "random", "-n", "2", d, "-o", tmp_path / "q1.h5")
    assert r.code == 0, r.err
    q = read_queries(tmp_path / "q1.h5")
    made = q.pool
    assert made.startswith(str(tmp_path)) and "made the default pool" in r.err
    r = cli("query", "--acq", "random", "-n", "2", d, "-o", tmp_path / "q2.h5")
    assert r.code == 0 and "made" not in r.err
    assert read_queries(tmp_path / "q2.h5").pool == made


def test_labels_exclude_pairs_and_train_the_scorer(cli, setup, tmp_path):
    d, pool = setup
    r = cli("query", pool, "--acq", "random", "-n", "8", "--seed", "0")
    q0 = r.out.strip()
    lab = tmp_path / "labels.h5"
    assert cli("label", "--oracle", q0, "-o", lab).code == 0
    r = cli("query", pool, "--acq", "ensem-dis", "--labels", lab, "-n", "5", "--seed", "1",
            "-o", tmp_path / "q1.h5", "--json")
    assert r.code == 0, r.err
    assert "fitting a ensemble model" in r.err
    q1 = read_queries(tmp_path / "q1.h5")
    assert q1.acquisition == "ensem-dis" and q1.model.startswith("fitted from")
    assert not set(q1.pair_index) & set(read_labels(lab).pair_index)
    assert (q1.score <= 0.25 + 1e-6).all() and (np.diff(q1.score) <= 1e-7).all()
    assert '"candidates": 592' in r.out  # 600 pairs minus the 8 labelled


def test_model_scoring_and_budget(cli, setup, tmp_path):
    d, pool = setup
    q0 = cli("query", pool, "--acq", "random", "-n", "6").out.strip()
    lab = tmp_path / "labels.h5"
    cli("label", "--oracle", q0, "-o", lab)
    model = tmp_path / "r.h5"
    r = cli("fit-reward", lab, "-o", model, "--members", "3", "--hidden", "16,16")
    assert r.code == 0, r.err
    r = cli("query", pool, "--model", model, "--labels", lab, "--acq", "ensem-info", "-n", "3",
            "--acq-beta", "10", "--budget-s", "5", "-o", tmp_path / "q.h5")
    assert r.code == 0, r.err
    q = read_queries(tmp_path / "q.h5")
    assert q.model == str(model) and q.search["beta"] == 10.0 and q.search["samples"] == 3
    assert q.search["scored"] == q.search["candidates"] == 594
    # the same command, the same queries
    r = cli("query", pool, "--model", model, "--labels", lab, "--acq", "ensem-info", "-n", "3",
            "--acq-beta", "10", "-o", tmp_path / "q-again.h5")
    np.testing.assert_array_equal(read_queries(tmp_path / "q-again.h5").pair_index,
                                  q.pair_index)


def test_bad_input_is_one_line_exit_2(cli, setup, tmp_path):
    d, pool = setup
    # labels for another dataset
    other = write_synthetic(tmp_path / "other.h5", n_episodes=30, mean_len=200, seed=5)
    op = cli("pool", other, "--snippets", "40", "--pairs", "100").out.strip()
    oq = cli("query", op, "--acq", "random", "-n", "3").out.strip()
    olab = tmp_path / "other-labels.h5"
    assert cli("label", "--oracle", oq, "-o", olab).code == 0
    r = cli("query", pool, "--labels", olab, "--acq", "ensem-dis")
    assert _one_line(r) and "another dataset" in r.err
    # a model of another observation size
    wide = write_synthetic(tmp_path / "wide.h5", n_episodes=20, mean_len=200, obs_dim=6)
    wq = cli("query", wide, "--acq", "random", "-n", "3", "-o", tmp_path / "wq.h5").out.strip()
    wl = tmp_path / "wl.h5"
    cli("label", "--oracle", wq, "-o", wl)
    wm = tmp_path / "wm.h5"
    assert cli("fit-reward", wl, "-o", wm, "--members", "2", "--hidden", "8").code == 0
    r = cli("query", pool, "--model", wm, "--acq", "ensem-dis")
    assert _one_line(r) and "size 6" in r.err and "4" in r.err
    # an empty labels file
    ds_sha = read_pool(pool).dataset_sha256
    empty = tmp_path / "empty.h5"
    write_labels(Labels.empty(str(d), ds_sha), empty, Provenance.make([]))
    r = cli("query", pool, "--labels", empty, "--acq", "ensem-dis")
    assert _one_line(r) and "no labels" in r.err
    # -n 0 and negative
    for n in ("0", "-3"):
        r = cli("query", pool, "--acq", "random", "-n", n)
        assert _one_line(r) and "-n" in r.err
    # unknown acquisition, a labels file as input, a missing file
    for args, what in ((("--acq", "bald"), "unknown acquisition"),
                       (("--acq", "random", "--budget-s", "0"), "--budget-s")):
        r = cli("query", pool, *args)
        assert _one_line(r) and what in r.err, r.err
    r = cli("query", empty, "--acq", "random")
    assert _one_line(r) and "'labels' file" in r.err
    r = cli("query", tmp_path / "missing.pool.h5", "--acq", "random")
    assert _one_line(r) and "no such file" in r.err
    # a pool whose dataset changed since
    cli("pool", d, "-o", tmp_path / "p2.h5", "--snippets", "20", "--pairs", "30")
    write_synthetic(d, n_episodes=30, mean_len=200, seed=11)
    r = cli("query", tmp_path / "p2.h5", "--acq", "random")
    assert _one_line(r) and "changed" in r.err


def test_all_pairs_labelled_is_one_line(cli, tmp_path):
    d = write_synthetic(tmp_path / "data.h5", n_episodes=30, mean_len=200)
    pool = cli("pool", d, "--snippets", "4", "--pairs", "6", "--heldout", "0").out.strip()
    q = cli("query", pool, "--acq", "random", "-n", "6").out.strip()
    r = cli("label", "--oracle", q, "-o", tmp_path / "l.h5")
    assert r.code == 0 and len(read_labels(tmp_path / "l.h5")) == 6
    r = cli("query", pool, "--acq", "random", "--labels", tmp_path / "l.h5")
    assert _one_line(r) and "all 6 candidate pairs are labelled" in r.err


# ---- queries file kind --------------------------------------------------------------------------

def _q(**kw):
    base = dict(pool="p.h5", pool_sha256="a" * 64, dataset="d.h5", dataset_sha256="b" * 64,
                pair_index=[4, 2], start_a=[0, 100], start_b=[50, 200], length=[50, 50],
                score=[0.25, 0.1], acquisition="ensem-dis", model="r.h5",
                search={"scored": 10})
    base.update(kw)
    return Queries(**base)


def test_queries_round_trip(tmp_path):
    p = write_queries(_q(), tmp_path / "q.h5", Provenance.make([], seed=3))
    q = read_queries(p)
    assert q.pair_index.tolist() == [4, 2] and q.score.dtype == np.float32
    assert q.acquisition == q.requested_acquisition == "ensem-dis"
    assert q.model == "r.h5" and q.search == {"scored": 10}
    q2 = read_queries(write_queries(_q(model=None, acquisition="random",
                                       requested_acquisition="drop-info"), tmp_path / "r.h5",
                                    Provenance.make([])))
    assert q2.model is None and q2.requested_acquisition == "drop-info"


def test_queries_rejections(tmp_path):
    with pytest.raises(FormatError, match="names no acquisition"):
        write_queries(_q(acquisition=""), tmp_path / "x.h5", Provenance.make([]))
    p = write_queries(_q(), tmp_path / "q.h5", Provenance.make([]))
    bad = tmp_path / "bad.h5"
    bad.write_bytes(p.read_bytes())
    with h5py.File(bad, "a") as h5:
        del h5["score"]
    with pytest.raises(FormatError, match="missing dataset 'score'"):
        read_queries(bad)
    bad2 = tmp_path / "bad2.h5"
    bad2.write_bytes(p.read_bytes())
    with h5py.File(bad2, "a") as h5:
        del h5["start_b"]
        h5["start_b"] = np.zeros(3, np.int64)
    with pytest.raises(FormatError, match="rows along 'K'"):
        read_queries(bad2)


def _brute_force_scores(model, ds, pool, measure, seed, beta):
    """Every pool pair's score from scratch: the model's posterior samples over every dataset
    row (MC-dropout masks fixed by the query's seed), snippet returns by plain sums, and the
    paper's formulas written out in float64."""
    rew = model.state_rewards(ds.observations, seed=seed).astype(np.float64)  # (S, T)
    L = pool.snippet_length
    ret = np.stack([rew[:, s:s + L].sum(1) for s in pool.starts], axis=1)  # (S, snippets)
    ra, rb = ret[:, pool.pairs[:, 0]], ret[:, pool.pairs[:, 1]]
    if measure == "dis":
        p = ((ra > rb) + 0.5 * (ra == rb)).mean(0)
        return p * (1 - p)

    def h(p):
        p = np.clip(p, 1e-300, 1 - 1e-16)
        return -(p * np.log(p) + (1 - p) * np.log1p(-p))

    ps = 1.0 / (1.0 + np.exp(-beta * (ra - rb)))
    return h(ps.mean(0)) - h(ps).mean(0)


@pytest.mark.parametrize("acq, beta", [("drop-dis", None), ("drop-info", None),
                                       ("drop-info", "10")])
def test_dropout_queries_are_the_brute_force_argmax(cli, setup, tmp_path, acq, beta):
    """`oprl query --acq drop-*` end to end (pool, oracle labels, an MC-dropout reward model)
    against a brute-force search over every unlabelled pair."""
    from oprl_cli.formats.dataset import read_dataset
    from oprl_cli.reward.model import load_reward_model

    d, pool = setup
    q0 = cli("query", pool, "--acq", "random", "-n", "6", "--seed", "0").out.strip()
    lab = tmp_path / "labels.h5"
    assert cli("label", "--oracle", q0, "-o", lab).code == 0
    model = tmp_path / "drop.h5"
    r = cli("fit-reward", lab, "-o", model, "--kind", "dropout", "--hidden", "16,16",
            "--mc-samples", "20", "--lr", "1e-3", "--epochs", "3")
    assert r.code == 0, r.err
    extra = ("--acq-beta", beta) if beta else ()
    r = cli("query", pool, "--model", model, "--labels", lab, "--acq", acq, "-n", "3",
            "--seed", "4", *extra, "-o", tmp_path / "q.h5")
    assert r.code == 0, r.err
    q = read_queries(tmp_path / "q.h5")
    assert q.acquisition == acq and len(q) == 3
    p = read_pool(pool)
    m = load_reward_model(model)
    brute = _brute_force_scores(m, read_dataset(d), p, acq.split("-")[1], 4,
                                float(beta) if beta else m.config.beta)
    free = np.ones(p.num_pairs, bool)
    free[read_labels(lab).pair_index] = False
    assert not set(q.pair_index) & set(np.flatnonzero(~free))
    best = brute[free].max()
    assert best > 0  # the model's samples disagree somewhere: the argmax means something
    assert brute[q.pair_index[0]] >= best - 1e-5, (brute[q.pair_index], best)
    np.testing.assert_allclose(q.score, brute[q.pair_index], rtol=1e-3, atol=1e-5)
    # best first, and no unlabelled pair outside the batch scores above its first pair
    assert (np.diff(q.score) <= 1e-7).all()
