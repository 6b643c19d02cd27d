"""`oprl labels merge` and `oprl info LABELS`'s agreement: several simulated annotators on one
small maze2d-umaze pool; the merged file round-trips and fit-reward reads it; bad input exits 2
with one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import run_cli
from oprl_cli.formats.common import Provenance
from oprl_cli.formats.labels import LABEL_NOT_GOLD, Labels, read_labels, write_labels

KNOBS = {"rational": [], "noisy": ["--beta", "1", "--mistake", "0.3"],
         "noisier": ["--beta", "1", "--mistake", "0.45"]}


def as_annotator(path, name):
    """Give every row of ``path`` one annotator name (what `--annotator` records)."""
    lab = read_labels(path)
    lab.annotator = [name] * len(lab)
    write_labels(lab, path, Provenance.make([], seed=0))


@pytest.fixture(scope="module")
def crowd(tmp_path_factory):
    d = tmp_path_factory.mktemp("crowd")
    ds = d / "umaze.h5"
    assert run_cli("collect", "maze2d-umaze", "--steps", "3000", "-o", ds).code == 0
    pool = d / "pool.h5"
    assert run_cli("pool", ds, "-o", pool, "--snippets", "30", "--pairs", "120", "--heldout",
                   "20", "--length", "20").code == 0
    q = d / "q.h5"
    assert run_cli("query", pool, "--acq", "random", "-n", "24", "-o", q, "--seed", "1").code == 0
    files = {}
    for k, (name, knobs) in enumerate(KNOBS.items()):
        f = d / f"{name}.h5"
        r = run_cli("label", "--oracle", q, "-o", f, "--seed", str(k), *knobs)
        assert r.code == 0, r.err
        as_annotator(f, name)
        files[name] = f
    return {"dir": d, "ds": ds, "pool": pool, "q": q, **files}


def test_merge_majority_round_trips_and_fit_reward_reads_it(crowd, tmp_path):
    out = tmp_path / "merged.h5"
    r = run_cli("labels", "merge", crowd["rational"], crowd["noisy"], crowd["noisier"], "-o", out,
                "--json")
    assert r.code == 0, r.err
    info = json.loads(r.out)
    assert info["output"] == str(out) and info["rows"] == 24 and info["answers"] == 72
    assert info["annotators"] == ["rational", "noisy", "noisier"]
    m = read_labels(out)
    votes = np.stack([read_labels(crowd[n]).label for n in KNOBS])  # same queries, same order
    a, b = (votes == 0).sum(0), (votes == 1).sum(0)
    want = np.where(a > b, 0, np.where(b > a, 1, 2))
    assert m.label.tolist() == want.tolist()
    assert m.start_a.tolist() == read_labels(crowd["rational"]).start_a.tolist()
    assert set(m.annotator) == {"majority"} and (m.gold == LABEL_NOT_GOLD).all()
    assert m.pool_sha256 == read_labels(crowd["rational"]).pool_sha256
    # the merged labels are closer to the rational teacher than the noisiest annotator alone
    rat = read_labels(crowd["rational"]).label
    assert (m.label == rat).mean() >= (read_labels(crowd["noisier"]).label == rat).mean()
    r = run_cli("fit-reward", out, "-o", tmp_path / "reward.h5", "--members", "2", "--hidden",
                "16", "--epochs", "1", "--pool", crowd["pool"])
    assert r.code == 0, r.err
    # soft keeps every vote; annotator=NAME one annotator's, byte-for-byte the same labels
    soft = tmp_path / "soft.h5"
    assert run_cli("labels", "merge", crowd["rational"], crowd["noisy"], "--rule", "soft", "-o",
                   soft).code == 0
    assert len(read_labels(soft)) == 48
    one = tmp_path / "one.h5"
    assert run_cli("labels", "merge", crowd["rational"], crowd["noisy"], "--rule",
                   "annotator=noisy", "-o", one).code == 0
    assert read_labels(one).label.tolist() == read_labels(crowd["noisy"]).label.tolist()


def test_merge_min_gold_accuracy_leaves_out_the_wrong(crowd, tmp_path):
    # the first 8 pairs are gold checks whose gold answer is the rational teacher's
    gold = read_labels(crowd["rational"]).label[:8]
    paths = []
    for n in KNOBS:
        lab = read_labels(crowd[n])
        g = np.full(len(lab), LABEL_NOT_GOLD, np.int8)
        g[:8] = gold
        lab.gold = g
        p = tmp_path / f"{n}.h5"
        write_labels(lab, p, Provenance.make([], seed=0))
        paths.append(p)
    acc = {n: float((read_labels(crowd[n]).label[:8] == gold).mean()) for n in KNOBS}
    x = (acc["rational"] + min(acc.values())) / 2
    assert min(acc.values()) < x <= 1.0
    out = tmp_path / "m.h5"
    r = run_cli("labels", "merge", *paths, "--min-gold-accuracy", f"{x}", "-o", out, "--json")
    assert r.code == 0, r.err
    left = json.loads(r.out)["left_out"]
    assert sorted(left) == sorted(n for n, a in acc.items() if a < x) and "left out" in r.err
    # info shows the gold agreement per annotator
    r = run_cli("info", *paths[:1], "--json")
    assert r.code == 0, r.err


def test_merge_bad_input_exits_2_with_one_line(crowd, tmp_path):
    other = tmp_path / "other.h5"
    assert run_cli("collect", "maze2d-umaze", "--steps", "500", "--seed", "7", "-o",
                   other).code == 0
    lab = read_labels(crowd["rational"])
    foreign = Labels(str(other), "f" * 64, None, lab.start_a[:2], lab.start_b[:2],
                     lab.length[:2], [-1, -1], lab.label[:2], lab.teacher[:2], lab.time[:2])
    fpath = tmp_path / "foreign.h5"
    write_labels(foreign, fpath, Provenance.make([], seed=0))
    empty = tmp_path / "empty.h5"
    write_labels(Labels.empty(lab.dataset, lab.dataset_sha256), empty, Provenance.make([]))
    cases = [
        ([crowd["rational"], fpath], "another dataset"),
        ([empty], "no answers to merge"),
        ([crowd["rational"], "--rule", "mean"], "unknown --rule"),
        ([crowd["rational"], "--rule", "annotator=dave"], "no answers by annotator 'dave'"),
        ([crowd["rational"], "--min-gold-accuracy", "1.5"], "--min-gold-accuracy"),
        ([tmp_path / "missing.h5"], "missing.h5"),
    ]
    for args, what in cases:
        r = run_cli("labels", "merge", *args, "-o", tmp_path / "x.h5")
        assert r.code == 2, (args, r.err)
        assert what in r.err and r.err.count("\n") == 1 and r.err.startswith("oprl: error:"), \
            r.err
        assert not (tmp_path / "x.h5").exists() and r.out == ""


def test_info_labels_agreement_table_and_json(crowd, tmp_path):
    both = tmp_path / "crowd.h5"
    assert run_cli("labels", "merge", crowd["rational"], crowd["noisy"], crowd["noisier"],
                   "--rule", "soft", "-o", both).code == 0
    r = run_cli("info", both, "--json")
    assert r.code == 0, r.err
    assert "NaN" not in r.out and "Infinity" not in r.out
    d = json.loads(r.out)
    a = d["agreement"]
    by = {e["name"]: e for e in a["annotators"]}
    assert set(by) == set(KNOBS) and all(e["pairs"] == 24 for e in by.values())
    # the rational annotator is the rational teacher (the dataset's rewards, beta = inf)
    assert by["rational"]["rational_teacher"]["agreement"] == 1.0
    assert by["noisier"]["rational_teacher"]["agreement"] < 1.0
    pw = {(p["a"], p["b"]): p for p in a["pairwise"]}
    rat = read_labels(crowd["rational"]).label
    noisy = read_labels(crowd["noisy"]).label
    assert pw[("rational", "noisy")]["agreement"] == pytest.approx(float((rat == noisy).mean()))
    assert a["fleiss_kappa"]["pairs"] == 24 and a["fleiss_kappa"]["raters"] == [3]
    assert "Fleiss' kappa" in r.err and "rational ~ noisy" in r.err and "Cohen's kappa" in r.err
