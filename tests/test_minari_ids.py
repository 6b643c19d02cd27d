"""A Minari dataset id (from the local Minari root) given to every command that takes a dataset,
directly or through a file that refers to it (pool, queries, labels). tests/test_minari_hub.py
covers info, pool, relabel, train-policy and eval by id; this file the rest."""

from __future__ import annotations

import json

import pytest

import minari_hub as mh
from oprl_cli.formats.labels import read_labels
from oprl_cli.formats.queries import read_queries

DSID = mh.POINTMAZE  # has an eval env and reference scores
POOL = ("--length", "10", "--snippets", "12", "--pairs", "30", "--heldout", "4")


@pytest.fixture(scope="module")
def hub(tmp_path_factory):
    root = tmp_path_factory.mktemp("minari-root")
    with mh.minari_root(root):
        mh.pointmaze_umaze(root)
    return root


@pytest.fixture
def root(hub, monkeypatch, tmp_path):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(hub))
    monkeypatch.chdir(tmp_path)
    return hub


@pytest.fixture
def labelled(root, cli, tmp_path):
    """pool ID -> query -> label --oracle: queries and labels that name the dataset by id."""
    r = cli("pool", DSID, *POOL, "-o", tmp_path / "pool.h5")
    assert r.code == 0, r.err
    q = tmp_path / "q.h5"
    r = cli("query", tmp_path / "pool.h5", "--acq", "random", "-n", "4", "--seed", "1", "-o", q)
    assert r.code == 0, r.err
    lab = tmp_path / "labels.h5"
    r = cli("label", "--oracle", q, "-o", lab)
    assert r.code == 0, r.err
    return {"pool": tmp_path / "pool.h5", "q": q, "labels": lab}


def test_query_with_a_dataset_id_makes_a_pool(root, cli, tmp_path):
    # (the default pool of this 240-step dataset has few 50-step snippets: ask for one pair)
    r = cli("query", DSID, "--acq", "random", "-n", "1", "--seed", "0", "-o", tmp_path / "q.h5")
    assert r.code == 0, r.err
    q = read_queries(tmp_path / "q.h5")
    assert q.dataset == DSID and len(q) == 1 and "made the default pool" in r.err


def test_label_and_fit_reward_on_queries_of_an_id(root, cli, labelled, tmp_path):
    lab = read_labels(labelled["labels"])
    assert lab.dataset == DSID and len(lab) == 4
    r = cli("fit-reward", labelled["labels"], "--members", "2", "--hidden", "8", "--epochs", "1",
            "-o", tmp_path / "m.h5")
    assert r.code == 0, r.err
    # and with the dataset named explicitly by its id
    r = cli("fit-reward", labelled["labels"], "--dataset", DSID, "--members", "2", "--hidden",
            "8", "--epochs", "1", "--pool", labelled["pool"], "-o", tmp_path / "m2.h5")
    assert r.code == 0, r.err
    # the model scores the id's pool
    r = cli("query", labelled["pool"], "--model", tmp_path / "m.h5", "--labels",
            labelled["labels"], "--acq", "ensem-dis", "-n", "1", "-o", tmp_path / "q2.h5")
    assert r.code == 0, r.err


def test_interactive_label_on_queries_of_an_id(root, cli, labelled, tmp_path, monkeypatch):
    monkeypatch.setenv("OPRL_TTY", "none")
    out = tmp_path / "live.h5"
    r = cli("label", "--interactive", "--oracle", labelled["q"], "-o", out)
    assert r.code == 0, r.err
    assert read_labels(out).dataset == DSID and len(read_labels(out)) == 4


def test_render_queries_of_an_id(root, cli, labelled, tmp_path):
    r = cli("render", labelled["q"], "-n", "1", "--size", "48", "-o", tmp_path / "gifs", "--json")
    assert r.code == 0, r.err
    assert len(list((tmp_path / "gifs").glob("*.gif"))) == 1


def test_learn_reward_on_an_id(root, cli, tmp_path):
    r = cli("learn-reward", DSID, *POOL, "--initial", "2", "--per-round", "1", "--rounds", "1",
            "--members", "2", "--hidden", "8", "-o", tmp_path / "run", "--json")
    assert r.code == 0, r.err
    assert json.loads(r.out)["labels"] == 3
    assert read_labels(tmp_path / "run" / "labels.h5").dataset == DSID


def test_degradation_on_an_id(root, cli, tmp_path):
    r = cli("degradation", DSID, "--algo", "bc", "--steps", "3", "--set", "hidden=[8]",
            "--seeds", "1", "--workers", "1", "--eval-episodes", "1", "--max-steps", "5",
            "--work-dir", tmp_path / "work", "-o", tmp_path / "deg.json")
    assert r.code == 0, r.err
    res = json.loads((tmp_path / "deg.json").read_text())
    assert res["dataset"] == DSID and set(res["table"]) == {"gt", "avg", "zero"}
