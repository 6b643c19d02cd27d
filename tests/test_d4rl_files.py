"""D4RL flat HDF5 files (observations, actions, rewards, terminals, timeouts, with or without
next_observations, reference scores in a metadata group) through pool / relabel / train-policy
/ eval."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from oprl_cli.formats.dataset import read_dataset
from oprl_cli.formats.eval_report import read_eval_report
from oprl_cli.formats.pool import read_pool
from oprl_cli.formats.policy import read_policy
from rl_fixtures import pendulum

REF_MIN, REF_MAX = -1500.0, -100.0  # made-up references for a 20-step Pendulum episode


def write_d4rl(path, ds, with_next: bool, refs: bool = True):
    with h5py.File(path, "w") as h5:
        h5["observations"] = ds.observations
        h5["actions"] = ds.actions
        h5["rewards"] = ds.rewards
        h5["terminals"] = ds.terminals
        h5["timeouts"] = ds.timeouts
        if with_next:
            h5["next_observations"] = ds.next_observations
        if refs:
            h5["metadata/ref_min_score"] = REF_MIN
            h5["metadata/ref_max_score"] = REF_MAX
        h5["infos/step"] = ds.infos["step"]
    return path


@pytest.fixture(scope="module")
def src():
    return pendulum(episodes=4, steps=20)


@pytest.fixture(scope="module", params=[True, False], ids=["next_obs", "no_next_obs"])
def d4rl(request, tmp_path_factory, src):
    p = tmp_path_factory.mktemp("d4rl") / "pendulum-random.hdf5"
    return write_d4rl(p, src, with_next=request.param), request.param


def test_reads_as_the_source_transitions(d4rl, src):
    p, with_next = d4rl
    ds = read_dataset(p)
    assert ds.source_format == "d4rl" and len(ds) == len(src)
    np.testing.assert_array_equal(ds.observations, src.observations)
    np.testing.assert_array_equal(ds.actions, src.actions)
    np.testing.assert_array_equal(ds.rewards, src.rewards)
    np.testing.assert_array_equal(ds.episode_ends, src.episode_ends)
    assert ds.meta["ref_min_score"] == REF_MIN and ds.meta["ref_max_score"] == REF_MAX
    inside = np.ones(len(ds), bool)
    inside[ds.episode_ends - 1] = False  # the last step of each episode
    if with_next:
        np.testing.assert_array_equal(ds.next_observations, src.next_observations)
    else:  # the next row is the next observation inside an episode
        np.testing.assert_array_equal(ds.next_observations[:-1][inside[:-1]],
                                      src.observations[1:][inside[:-1]])
        np.testing.assert_array_equal(ds.next_observations[inside],
                                      src.next_observations[inside])


def test_pool_relabel_train_and_eval(cli, d4rl, tmp_path):
    p, _ = d4rl
    r = cli("pool", p, "--length", "5", "--snippets", "10", "--pairs", "20", "--heldout", "3",
            "-o", tmp_path / "pool.h5")
    assert r.code == 0, r.err
    pool = read_pool(tmp_path / "pool.h5")
    assert pool.dataset == str(p) and pool.num_pairs == 20
    ends = read_dataset(p).episode_ends
    for s in pool.starts:  # every snippet inside one episode
        assert np.searchsorted(ends, s, "right") == np.searchsorted(ends, s + 4, "right")
    r = cli("relabel", p, "--reward", "zero", "-o", tmp_path / "zero.h5")
    assert r.code == 0, r.err
    z = read_dataset(tmp_path / "zero.h5")
    assert (z.rewards == 0).all() and len(z) == len(read_dataset(p))
    assert z.meta["ref_min_score"] == REF_MIN
    r = cli("train-policy", p, "--algo", "iql", "--steps", "20", "--hidden", "8",
            "--threads", "1", "-o", tmp_path / "pol.h5")
    assert r.code == 0, r.err
    pf = read_policy(tmp_path / "pol.h5")
    assert pf.dataset_meta["ref_max_score"] == REF_MAX
    # no env in a D4RL file: --env names it, and the file's references give the D4RL score
    r = cli("eval", tmp_path / "pol.h5", "--env", "Pendulum-v1", "--episodes", "2",
            "--max-steps", "20", "-o", tmp_path / "ev.h5", "--json")
    assert r.code == 0, r.err
    rep = read_eval_report(tmp_path / "ev.h5")
    want = 100.0 * (rep.returns.mean(axis=1) - REF_MIN) / (REF_MAX - REF_MIN)
    summary = json.loads(r.out)["summary"]
    np.testing.assert_allclose(summary["d4rl_score"]["units"], want)
    assert (rep.lengths == 20).all()


def test_a_file_without_references_has_no_d4rl_score(cli, tmp_path, src):
    p = write_d4rl(tmp_path / "norefs.hdf5", src, with_next=True, refs=False)
    r = cli("train-policy", p, "--algo", "bc", "--steps", "5", "--hidden", "8",
            "-o", tmp_path / "pol.h5")
    assert r.code == 0, r.err
    r = cli("eval", tmp_path / "pol.h5", "--env", "Pendulum-v1", "--episodes", "1",
            "--max-steps", "5", "-o", tmp_path / "ev.h5", "--json")
    assert r.code == 0, r.err
    assert "d4rl_score" not in json.loads(r.out)["summary"]
