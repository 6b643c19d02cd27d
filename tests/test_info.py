"""`oprl info` summarises what a file holds (issue 12 item 4); fit-reward finds the labels' pool
through their provenance and records held-out accuracy in the model file."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import run_cli
from oprl_cli.formats.common import Provenance
from oprl_cli.formats.dataset import read_dataset, write_dataset
from oprl_cli.formats.labels import read_labels
from oprl_cli.formats.pool import read_pool
from oprl_cli.formats.queries import read_queries
from oprl_cli.reward.fit import pair_accuracy
from oprl_cli.reward.model import load_reward_model
from reward_helpers import write_synthetic
from rl_fixtures import pendulum

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def piped(tmp_path_factory):
    """examples/pipe.sh (pool | query | label | fit-reward, real pipes), no --pool anywhere."""
    d = tmp_path_factory.mktemp("piped")
    data = write_synthetic(d / "data.h5", n_episodes=30, mean_len=200)
    env = dict(os.environ, OPRL=f"{sys.executable} -m oprl_cli")
    p = subprocess.run(["bash", str(ROOT / "examples" / "pipe.sh"), str(data), "--members", "2",
                        "--hidden", "16,16", "--epochs", "2"], capture_output=True, text=True,
                       env=env, cwd=d, timeout=900)
    assert p.returncode == 0, p.stderr
    model = Path(p.stdout.strip())
    files = {"data": data, "model": model}
    for kind in ("pool", "queries", "labels"):
        found = [f for f in d.glob("*.h5") if f != data and f != model and
                 json.loads(run_cli("info", f, "--json").out)["kind"] == kind]
        assert len(found) == 1, (kind, sorted(d.iterdir()))
        files[kind] = found[0]
    return files, p.stderr


def info(cli, path) -> dict:
    r = cli("info", str(path), "--json")
    assert r.code == 0, r.err
    return json.loads(r.out)


def test_piped_reward_model_reports_heldout_accuracy(cli, piped):
    files, err = piped
    d = info(cli, files["model"])
    assert d["kind"] == "reward-model"
    acc = d["heldout_accuracy"]
    assert isinstance(acc, float) and 0.0 <= acc <= 1.0
    pool = read_pool(files["pool"])
    assert d["heldout_pairs"] == pool.heldout.shape[0] > 0
    assert Path(d["heldout_pool"]).resolve() == files["pool"].resolve()
    assert "queries" in d["heldout_pool_via"]
    assert "held-out pairwise accuracy" in " ".join(err.split())
    # the recorded number is the model's accuracy on that pool's held-out pairs
    model = load_reward_model(files["model"])
    ds = read_dataset(files["data"])
    assert acc == pytest.approx(pair_accuracy(model, ds, *pool.pair_rows(heldout=True)),
                                abs=1e-9)


def test_no_heldout_accuracy_when_rewards_are_not_ground_truth(cli, piped, tmp_path):
    """A relabelled dataset's rewards are not its ground truth: no accuracy against them."""
    files, _ = piped
    lab = read_labels(files["labels"])
    ds = read_dataset(files["data"])
    ds.meta = dict(ds.meta, reward={"source": "zero"})
    fake = write_dataset(ds, tmp_path / "relabelled.h5", Provenance.make(seed=0), fmt="hdf5")
    lab_path = tmp_path / "labels.h5"
    lab_path.write_bytes(files["labels"].read_bytes())
    r = cli("fit-reward", str(lab_path), "--dataset", str(fake), "--members", "2", "--hidden",
            "8", "--epochs", "1", "-o", str(tmp_path / "m.h5"))
    if r.code == 0:  # labels carry the original dataset's hash: a refusal is right too
        d = info(cli, tmp_path / "m.h5")
        assert d.get("heldout_accuracy") is None and d["heldout"] == "not measured"
    else:
        assert r.code == 2 and "another dataset" in r.err
    assert len(lab) > 0


def test_info_summarises_labels_queries_pool_and_model(cli, piped):
    files, _ = piped
    lab = read_labels(files["labels"])
    d = info(cli, files["labels"])
    a = d["answers"]
    assert a["total"] == len(lab) == 5
    assert [a["A"], a["B"], a["equal"], a["skipped"]] == \
        [int((lab.label == k).sum()) for k in (0, 1, 2, -1)]
    assert sum(d["teachers"].values()) == len(lab)
    assert all(t.startswith("oracle:") for t in d["teachers"])
    assert Path(d["pool"]["path"]).resolve() == files["pool"].resolve()
    assert d["pool"]["sha256"] == lab.pool_sha256 and d["dataset"] == lab.dataset

    q = read_queries(files["queries"])
    d = info(cli, files["queries"])
    assert d["queries"] == len(q) and d["acquisition"] == "random"
    assert d["score"]["min"] == pytest.approx(float(q.score.min()))
    assert d["score"]["max"] == pytest.approx(float(q.score.max()))

    pool = read_pool(files["pool"])
    d = info(cli, files["pool"])
    assert d["snippets"]["total"] == pool.starts.shape[0]
    assert d["snippets"]["heldout"] == int(pool.heldout_snippet.sum())
    assert d["pairs"] == {"candidate": pool.pairs.shape[0], "heldout": pool.heldout.shape[0]}
    assert d["snippet_length"] == pool.snippet_length

    m = load_reward_model(files["model"])
    d = info(cli, files["model"])
    assert d["reward_kind"] == "ensemble" and d["members"] == 2
    assert d["architecture"] == [m.obs_dim, 16, 16, 1]
    assert d["trained_on"]["pairs"] == 5 and d["trained_on"]["answers"]["total"] == 5
    assert d["epochs"] == 2 and d["epochs_total"] == 2
    assert d["train_loss"] == pytest.approx(m.metrics["train_loss"])
    assert 0.0 <= d["train_accuracy"] <= 1.0
    # the table on stderr carries the same content
    r = cli("info", str(files["model"]))
    table = " ".join(r.err.split())
    assert "heldout accuracy" in table and "2-member ensemble" in table
    r = cli("info", str(files["labels"]))
    assert "answers" in r.err and "teachers" in r.err


def test_warm_start_counts_total_epochs(cli, piped, tmp_path):
    files, _ = piped
    out = tmp_path / "warm.h5"
    r = cli("fit-reward", str(files["labels"]), "--init", str(files["model"]), "-o", str(out))
    assert r.code == 0, r.err
    d = info(cli, out)
    assert d["epochs"] == 1 and d["epochs_total"] == 3 and d["warm_start"] is True


def test_info_summarises_policy_and_eval_report(cli, tmp_path):
    from oprl_cli.rl.train import save_policy, train

    ds = pendulum(episodes=3, steps=20)
    ds.meta = dict(ds.meta, reward={"source": "model", "model": "reward-7.h5",
                                    "normalize": "standard"})
    write_dataset(ds, tmp_path / "pend.h5", Provenance.make(seed=0))
    res = train(ds, "bc", config={"hidden": [8]}, total=7, seed=0, threads=1,
                dataset_ref=str(tmp_path / "pend.h5"))
    pol = save_policy(res, tmp_path / "pol.h5", Provenance.make(seed=0))
    d = info(cli, pol)
    assert d["algo"] == "bc"
    assert d["training_length"] == {"units": 7, "total": 7, "unit": "step"}
    assert "reward-7.h5" in d["training_reward"] and "standard" in d["training_reward"]
    from oprl_cli.formats.policy import read_policy

    assert d["config"]["hidden"] == [8] and d["config"] == read_policy(pol).config  # as trained
    assert "hidden=[8]" in " ".join(cli("info", str(pol)).err.split())
    res2 = train(ds, "bc", config={"hidden": [8]}, total=3, seed=1, threads=1)
    pol2 = save_policy(res2, tmp_path / "pol2.h5", Provenance.make(seed=1))
    rep = tmp_path / "eval.h5"
    r = cli("eval", str(pol), str(pol2), "--episodes", "2", "--seeds", "0,1", "-o", str(rep))
    assert r.code == 0, r.err
    d = info(cli, rep)
    from oprl_cli.formats.eval_report import read_eval_report

    er = read_eval_report(rep)
    rows = {Path(row["policy"]).name: row for row in d["scores"]}
    assert set(rows) == {"pol.h5", "pol2.h5"}
    for i, p in enumerate(er.policies):
        sel = er.unit_policy == i
        row = rows[Path(p["path"]).name]
        assert row["units"] == 2 and row["episodes"] == 4
        assert row["return"]["mean"] == pytest.approx(float(er.returns[sel].mean()))
    assert "score" in " ".join(cli("info", str(rep)).err.split())


def test_info_task_counts_the_datasets_own_behaviour(cli, tmp_path):
    """`info DATASET --task NAME`: the task's return and metric per episode of the data (the
    "data" column of the CartPole table), counted as eval counts a policy's episodes."""
    import numpy as np

    from oprl_cli.formats.dataset import read_dataset

    ds_path = tmp_path / "cp.h5"
    assert cli("collect", "cartpole-free", "--steps", "2000", "--seed", "3", "-o",
               str(ds_path)).code == 0
    r = cli("info", str(ds_path), "--task", "cartpole-windmill-cw", "--json")
    assert r.code == 0, r.err
    tm = json.loads(r.out)["task_metrics"]
    assert tm["name"] == "cartpole-windmill-cw" and tm["episodes"] == 10
    ds = read_dataset(ds_path)
    per_ep = [float(((ds.next_observations[a:b, 3] > 0)
                     & (np.abs(ds.next_observations[a:b, 0]) <= 2.4)).sum())
              for a, b in ds.episodes()]
    assert tm["behaviour"]["steps"]["mean"] == pytest.approx(np.mean(per_ep))
    assert tm["behaviour"]["steps"]["max"] == max(per_ep)
    assert tm["return"]["mean"] == pytest.approx(np.mean(per_ep))
    assert tm["behaviour"]["steps"]["se"] == pytest.approx(np.std(per_ep, ddof=1) / np.sqrt(10))
    assert "task cartpole-windmill-cw" in " ".join(cli("info", str(ds_path), "--task",
                                                       "cartpole-windmill-cw").err.split())
    r = cli("info", str(ds_path), "--task", "no-such-task")
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1 and "no-such-task" in r.err
    q = tmp_path / "pool.h5"
    assert cli("pool", str(ds_path), "--snippets", "20", "--pairs", "50", "--heldout", "10",
               "-o", str(q)).code == 0
    r = cli("info", str(q), "--task", "cartpole-windmill-cw")
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1 and "--task" in r.err
