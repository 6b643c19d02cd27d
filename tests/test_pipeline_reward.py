"""The reward-learning commands composed with real shell pipes, as a user runs them."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import slow_scale
from oprl_cli.formats.labels import read_labels
from oprl_cli.formats.queries import read_queries
from oprl_cli.reward.model import load_reward_model
from reward_helpers import write_synthetic

ROOT = Path(__file__).resolve().parents[1]
OPRL = f"{sys.executable} -m oprl_cli"


def _bash(script: str, *args, env=None, cwd=None) -> subprocess.CompletedProcess:
    e = dict(os.environ, OPRL=OPRL, **(env or {}))
    return subprocess.run(["bash", script, *map(str, args)], capture_output=True, text=True,
                          env=e, cwd=cwd, timeout=900)


def test_pool_query_label_fit_pipe(tmp_path):
    """examples/pipe.sh: oprl pool DATA | oprl query --acq random -n 5 | oprl label --oracle
    | oprl fit-reward, through real pipes."""
    data = write_synthetic(tmp_path / "data.h5", n_episodes=40, mean_len=250)
    p = _bash(ROOT / "examples" / "pipe.sh", data, "--members", "3", "--hidden", "32,32")
    assert p.returncode == 0, p.stderr
    out = p.stdout.strip().splitlines()
    assert len(out) == 1, p.stdout  # stdout carries only the final path
    model = load_reward_model(out[0])
    assert model.config.members == 3 and model.obs_dim == 4
    lab = read_labels(tmp_path / "data.labels.h5")
    assert len(lab) == 5 and model.metrics["pairs"] == 5
    assert "random" in p.stderr  # the query stage says it asked random initial pairs
    q = read_queries(tmp_path / "data.queries.h5")
    assert q.pool == str(tmp_path / "data.pool.h5")


def test_pipe_failure_is_one_line(tmp_path):
    cmd = f"{OPRL} pool {tmp_path / 'missing.h5'} | {OPRL} query --acq random -n 5"
    p = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=600)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert lines[0].startswith("oprl: error:") and "missing.h5" in lines[0]
    assert "did the previous pipeline step fail" in lines[-1]


@pytest.mark.slow
def test_shell_loop_equals_learn_reward(tmp_path):
    rounds = slow_scale(1, 3)
    data = write_synthetic(tmp_path / "data.h5", n_episodes=40, mean_len=250, seed=4)
    pool_opts = "--snippets 60 --pairs 600 --heldout 100"
    small = "--members 3 --hidden 32,32"
    p = _bash(ROOT / "examples" / "active_loop.sh", data, "ensem-dis", rounds, 3, tmp_path / "sh",
              env={"POOL_OPTS": pool_opts, "FIT_OPTS": small})
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == str(tmp_path / "sh" / "reward.h5")
    r = subprocess.run([sys.executable, "-m", "oprl_cli", "learn-reward", str(data), "--acq",
                        "ensem-dis", "--rounds", str(rounds), "--seed", "3", *pool_opts.split(),
                        *small.split(),
                        "-o", str(tmp_path / "lr")], capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stderr
    for k in range(rounds + 1):
        a = read_queries(tmp_path / "sh" / f"queries-{k:02d}.h5")
        b = read_queries(tmp_path / "lr" / f"queries-{k:02d}.h5")
        np.testing.assert_array_equal(a.pair_index, b.pair_index)
    la, lb = read_labels(tmp_path / "sh" / "labels.h5"), read_labels(tmp_path / "lr" / "labels.h5")
    np.testing.assert_array_equal(la.label, lb.label)
    np.testing.assert_array_equal(la.start_a, lb.start_a)
    ma = load_reward_model(tmp_path / "sh" / "reward.h5")
    mb = load_reward_model(tmp_path / "lr" / "reward.h5")
    for (wa, _), (wb, _) in zip(ma.layers, mb.layers):
        np.testing.assert_allclose(wa.numpy(), wb.numpy(), atol=1e-6)
