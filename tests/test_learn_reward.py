"""`oprl learn-reward`: the in-process active loop learns, and writes what the separate
commands would."""

from __future__ import annotations

import json

import numpy as np
import pytest

from oprl_cli.formats.labels import read_labels
from oprl_cli.formats.queries import read_queries
from oprl_cli.reward.model import load_reward_model
from reward_helpers import write_synthetic

POOL = ("--snippets", "60", "--pairs", "800", "--heldout", "300")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_synthetic(tmp_path_factory.mktemp("lr") / "data.h5", n_episodes=40,
                           mean_len=250, seed=2)


SEEDS = (1, 2, 3, 4)


def _learn(cli, data, out, acq, seed):
    # small networks and a larger learning rate keep this quick; the loop is the real one
    r = cli("learn-reward", data, "--acq", acq, "--initial", "2", "--per-round", "4",
            "--rounds", "6", "--members", "5", "--hidden", "64,64", "--lr", "1e-3",
            "--epochs-round", "3", *POOL, "--seed", str(seed), "-o", out, "--json")
    assert r.code == 0, r.err
    return r, json.loads(r.out)


def test_ensemble_disagreement_beats_random_queries_over_seeds(cli, data, tmp_path):
    """The active method against its baseline, over several seeds (one seed can go either way:
    random acquisition alone passes a one-seed "accuracy rises" check at 2 of 3 seeds)."""
    auc, gain = {}, []
    for acq in ("ensem-dis", "random"):
        auc[acq] = []
        for seed in SEEDS:
            r, s = _learn(cli, data, tmp_path / f"{acq}-{seed}", acq, seed)
            hist = s["history"]
            assert [h["labels"] for h in hist] == [2, 6, 10, 14, 18, 22, 26]
            acc = [h["heldout_accuracy"] for h in hist]
            auc[acq].append(np.mean(acc[1:]))  # mean held-out accuracy over the 6 rounds
            if acq == "ensem-dis":
                gain.append(acc[-1] - acc[0])
                assert "round  6:  26 labels" in r.err and "held-out accuracy" in r.err
                assert s["output"] == str(tmp_path / f"{acq}-{seed}" / "reward.h5")
    # both start from the same 2 random pairs, so round 0 is the same model
    # measured (seeds 1-4): ensem-dis 0.870 0.951 0.856 0.917, random 0.740 0.907 0.849 0.873
    diff = np.mean(auc["ensem-dis"]) - np.mean(auc["random"])
    assert diff >= 0.03, auc
    # and more labels rank unseen pairs better (measured gains 0.21 0.13 0.15 0.01)
    assert np.mean(gain) >= 0.08, gain


def test_loop_files_equal_the_separate_commands(cli, data, tmp_path):
    seed = 7
    run = tmp_path / "loop"
    small = ("--members", "3", "--hidden", "32,32")
    r = cli("learn-reward", data, "--acq", "ensem-info", "--initial", "3", "--rounds", "2",
            *POOL, *small, "--seed", str(seed), "-o", run, "--keep-models")
    assert r.code == 0, r.err
    names = sorted(p.name for p in run.iterdir())
    assert names == ["labels.h5", "pool.h5", "queries-00.h5", "queries-01.h5", "queries-02.h5",
                     "reward-00.h5", "reward-01.h5", "reward-02.h5", "reward.h5",
                     "summary.json"]
    # the same loop with the separate commands (as examples/active_loop.sh does)
    sep = tmp_path / "sep"
    sep.mkdir()
    pool = cli("pool", data, *POOL, "--seed", str(seed), "-o", sep / "pool.h5").out.strip()
    lab, rew = sep / "labels.h5", sep / "reward.h5"
    q = cli("query", pool, "--acq", "ensem-info", "-n", "3", "--seed", str(seed),
            "-o", sep / "q0.h5").out.strip()
    assert cli("label", "--oracle", q, "-o", lab, "--seed", str(seed)).code == 0
    fit = ("--batch-size", "1", *small)  # learn-reward's default batch size
    assert cli("fit-reward", lab, "-o", rew, "--seed", str(seed), *fit).code == 0
    for k in (1, 2):
        s = str(seed + k)
        q = cli("query", pool, "--model", rew, "--labels", lab, "--acq", "ensem-info", "-n", "1",
                "--seed", s, "-o", sep / f"q{k}.h5").out.strip()
        assert cli("label", "--oracle", q, "-o", lab, "--seed", s).code == 0
        r = cli("fit-reward", lab, "--init", rew, "--seed", s, "-o", rew, "--force", *fit)
        assert r.code == 0, r.err
    for k in range(3):
        a, b = read_queries(run / f"queries-{k:02d}.h5"), read_queries(sep / f"q{k}.h5")
        np.testing.assert_array_equal(a.pair_index, b.pair_index)
        assert a.acquisition == b.acquisition
    la, lb = read_labels(run / "labels.h5"), read_labels(lab)
    for f in ("start_a", "start_b", "length", "label", "pair_index"):
        np.testing.assert_array_equal(getattr(la, f), getattr(lb, f))
    ma, mb = load_reward_model(run / "reward.h5"), load_reward_model(rew)
    for (wa, ba), (wb, bb) in zip(ma.layers, mb.layers):
        np.testing.assert_allclose(wa.numpy(), wb.numpy(), rtol=0, atol=1e-6)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["labels"] == 5 and len(summary["history"]) == 3
    assert summary["history"][0]["acquisition"] == "random"


def test_learn_reward_bad_input(cli, data, tmp_path):
    for args, what in ((("--acq", "drop-dis", "--kind", "ensemble"), "--kind"),
                       (("--teacher", "human"), "--teacher"),
                       (("--initial", "0"), "--initial"),
                       (("--mistake", "3"), "--mistake")):
        r = cli("learn-reward", data, *args, "-o", tmp_path / "x")
        assert r.code == 2 and len(r.err.strip().splitlines()) == 1 and what in r.err, r.err


def test_learn_reward_from_a_pool_with_a_task_teacher(cli, data, tmp_path):
    pool = cli("pool", data, *POOL, "-o", tmp_path / "p.h5").out.strip()
    r = cli("learn-reward", pool, "--acq", "drop-info", "--rounds", "1", "--initial", "2",
            "--per-round", "2", "--hidden", "16,16", "--mc-samples", "8", "--task", "maze-dense",
            "--mistake", "0.5", "--seed", "3", "-o", tmp_path / "run")
    assert r.code == 0, r.err
    run = tmp_path / "run"
    assert not (run / "pool.h5").exists()
    q = read_queries(run / "queries-01.h5")
    assert q.pool == pool and q.acquisition == "drop-info" and len(q) == 2
    assert q.search["samples"] == 8
    lab = read_labels(run / "labels.h5")
    assert len(lab) == 4 and lab.teacher[0].startswith("oracle:maze-dense") and \
        "mistake=0.5" in lab.teacher[0]
    assert load_reward_model(r.out.strip()).config.kind == "dropout"


def test_learn_reward_takes_the_labels_lock_before_it_touches_the_folder(cli, data, tmp_path):
    """A labelling session writing the run folder's labels.h5 holds its lock: learn-reward
    --force stops with one line before it removes anything (it used to delete the folder
    first), and a run that gets the lock holds it to the end."""
    from oprl_cli.locking import labels_lock, lock_path

    out = tmp_path / "run"
    out.mkdir()
    labels = out / "labels.h5"
    labels.write_bytes(b"a person's answers")
    args = ("learn-reward", data, "--initial", "2", "--rounds", "0", "--members", "2",
            "--hidden", "8", *POOL, "-o", out)
    with labels_lock(labels):
        r = cli(*args, "--force")
        assert r.code == 2 and "another oprl session is writing this labels file" in r.err
        assert labels.read_bytes() == b"a person's answers"
        assert sorted(p.name for p in out.iterdir()) == ["labels.h5", "labels.h5.lock"]
    r = cli(*args, "--force")
    assert r.code == 0, r.err
    assert len(read_labels(labels)) == 2 and not lock_path(labels).exists()
