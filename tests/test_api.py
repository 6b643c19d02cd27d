"""The public Python API (oprl_cli.api): one function per stage, the same results as the CLI."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from oprl_cli.formats.common import Provenance
from oprl_cli.formats.dataset import write_dataset
from rl_fixtures import pendulum


def test_import_is_cheap_and_stages_are_attributes():
    code = ("import sys, oprl_cli as oprl; assert 'torch' not in sys.modules; "
            "assert 'oprl_cli.api' not in sys.modules; f = oprl.choose_queries; "
            "assert 'torch' not in sys.modules; import oprl_cli.collectors, oprl_cli.relabelling; "
            "import inspect; assert oprl.collect is oprl.api.collect and oprl.relabel is "
            "oprl.api.relabel; assert list(inspect.signature(oprl.relabel).parameters)[:3] == "
            "['dataset', 'reward', 'output']; print(sorted(oprl.__all__))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    for name in ("collect", "pool", "choose_queries", "label", "fit_reward", "relabel",
                 "train_policy", "evaluate", "degradation"):
        assert name in p.stdout


def test_the_pipeline_in_python_equals_the_cli(cli, tmp_path):
    import oprl_cli as oprl
    from oprl_cli.formats.labels import read_labels
    from oprl_cli.formats.queries import read_queries

    ds = pendulum(episodes=10, steps=40)
    d = str(write_dataset(ds, tmp_path / "pend.h5", Provenance.make(seed=0)))
    pool = oprl.pool(d, length=10, snippets=30, pairs=120, heldout=10, seed=1)
    assert pool.path.exists() and pool.pool.num_pairs > 0
    q0 = oprl.choose_queries(str(pool.path), "ensem-dis", 6, output=tmp_path / "q0.h5", seed=2)
    assert q0.queries.acquisition == "random" and "no labels yet" in q0.scorer.note
    lab = oprl.label(q0.path, tmp_path / "lab.h5", seed=2)
    assert lab.total == 6 and len(read_labels(lab.path)) == 6
    fit = oprl.fit_reward(lab.path, tmp_path / "r.h5", members=2, hidden=(16,), epochs=2,
                          pool=pool.path)
    assert fit.path.exists() and "heldout_accuracy" in fit.metrics
    q1 = oprl.choose_queries(str(pool.path), "ensem-dis", 3, model=fit.path, labels=lab.path,
                             output=tmp_path / "q1.h5", seed=3)
    assert q1.queries.acquisition == "ensem-dis" and q1.scorer.source == "given"
    assert not set(q1.queries.pair_index) & set(read_queries(q0.path).pair_index)
    # the CLI gives the same queries from the same inputs and seed
    r = cli("query", pool.path, "--acq", "ensem-dis", "-n", "3", "--model", fit.path,
            "--labels", lab.path, "--seed", "3", "-o", tmp_path / "q1cli.h5")
    assert r.code == 0, r.err
    qc = read_queries(tmp_path / "q1cli.h5")
    np.testing.assert_array_equal(qc.pair_index, q1.queries.pair_index)
    np.testing.assert_array_equal(qc.score, q1.queries.score)
    rel = oprl.relabel(d, fit.path, tmp_path / "rel.h5")
    assert rel.dataset.meta["reward"]["source"] == "model" and rel.path.exists()
    pol = oprl.train_policy(rel.path, "bc", tmp_path / "pol.h5", length=20,
                            config={"hidden": [8]})
    assert pol.result.units == 20 and pol.algorithm.unit == "step"
    ev = oprl.evaluate([pol.path], tmp_path / "ev.h5", episodes=2)
    assert ev.report.returns.shape == (1, 2) and ev.path.exists()
