"""One list per extension point: an in-tree algorithm or acquisition is one file plus one
registration line (CONTRIBUTING's table). A copy of the package gets a throwaway of each and
nothing else; the commands, their help texts and the import-graph rules then take them."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from oprl_cli.formats.common import Provenance
from oprl_cli.formats.dataset import write_dataset
from oprl_cli.formats.queries import read_queries
from reward_helpers import write_synthetic
from rl_fixtures import pendulum
from test_structure import find_cycle, import_graph, layer_of, upward_edges

ROOT = Path(__file__).resolve().parents[1]

ALGO_FILE = '''"""A throwaway algorithm: BC under another name and a short default run."""
from oprl_cli.rl.bc import BC


class Throwaway(BC):
    name = "throwaway-algo"
    default_length = 7
    checkpoint_every = 5
'''
ALGO_LINE = '    "throwaway-algo": "oprl_cli.rl.throwaway:Throwaway",\n'

ACQ_FILE = '''"""A throwaway acquisition: the spread of R_A - R_B over an ensemble's members."""
import numpy as np

from oprl_cli.reward.acquisition import Acquisition


def gap_std(ret_a, ret_b, beta):
    return np.std(ret_a - ret_b, axis=0)


THROWAWAY = Acquisition("throwaway-acq", "ensemble", gap_std, "spread of R_A - R_B")
'''
ACQ_LINE = 'ACQUISITION_REGISTRY.register("throwaway-acq", "oprl_cli.reward.throwaway:THROWAWAY")\n'


def _copy_with_throwaways(dest: Path) -> Path:
    pkg = dest / "oprl_cli"
    shutil.copytree(ROOT / "oprl_cli", pkg, ignore=shutil.ignore_patterns("__pycache__"))
    (pkg / "rl" / "throwaway.py").write_text(ALGO_FILE)
    init = pkg / "rl" / "__init__.py"
    text = init.read_text()
    anchor = '    "bear": "oprl_cli.rl.bear:BEAR",\n'
    assert anchor in text  # the one list of built-in algorithms
    init.write_text(text.replace(anchor, anchor + ALGO_LINE))
    (pkg / "reward" / "throwaway.py").write_text(ACQ_FILE)
    acq = pkg / "reward" / "acquisition.py"
    acq.write_text(acq.read_text() + ACQ_LINE)
    return pkg


#: runs the commands given as JSON in one process (one start-up instead of one per command)
DRIVER = """
import contextlib, io, json, sys
import oprl_cli
from oprl_cli.cli import main
runs = [{"package": oprl_cli.__file__}]
for argv in json.loads(sys.argv[1]):
    buf, code = io.StringIO(), 0
    with contextlib.redirect_stdout(buf):
        try:
            main(argv)
        except SystemExit as e:
            code = e.code or 0
    runs.append({"argv": argv, "code": code, "out": buf.getvalue()})
    if code:
        break
print(json.dumps(runs))
"""


def test_a_throwaway_algorithm_and_acquisition_need_no_other_edit(tmp_path):
    pkg = _copy_with_throwaways(tmp_path / "tree")
    # the rules of the import graph hold for the copy, with its new modules in their layers
    graph = import_graph(pkg)
    assert {"oprl_cli.rl.throwaway", "oprl_cli.reward.throwaway"} <= set(graph)
    assert all(layer_of(m) is not None for m in graph)
    assert find_cycle(graph) is None and upward_edges(graph) == []
    pend = write_dataset(pendulum(episodes=2, steps=10), tmp_path / "pend.h5", Provenance.make())
    data = write_synthetic(tmp_path / "data.h5", n_episodes=12, mean_len=60, seed=0)
    t = str(tmp_path)
    commands = [
        ["train-policy", "--help"], ["degradation", "--help"], ["query", "--help"],
        ["train-policy", str(pend), "--algo", "throwaway-algo", "--hidden", "8", "--json",
         "-o", f"{t}/p.h5"],
        ["eval", f"{t}/p.h5", "--episodes", "1", "-o", f"{t}/e.h5"],
        ["pool", str(data), "--length", "10", "--snippets", "30", "--pairs", "100",
         "--heldout", "0", "-o", f"{t}/pool.h5"],
        ["query", f"{t}/pool.h5", "--acq", "random", "-n", "4", "-o", f"{t}/q0.h5"],
        ["label", "--oracle", f"{t}/q0.h5", "-o", f"{t}/labels.h5"],
        ["fit-reward", f"{t}/labels.h5", "--members", "2", "--hidden", "8", "--epochs", "1",
         "-o", f"{t}/r.h5"],
        ["query", f"{t}/pool.h5", "--acq", "throwaway-acq", "--model", f"{t}/r.h5",
         "--labels", f"{t}/labels.h5", "-n", "2", "-o", f"{t}/q1.h5"],
    ]
    env = dict(os.environ, PYTHONPATH=str(pkg.parent), OPRL_THREADS="1")
    p = subprocess.run([sys.executable, "-c", DRIVER, json.dumps(commands)], env=env,
                       capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    first, *runs = json.loads(p.stdout.splitlines()[-1])
    assert first["package"] == str(pkg / "__init__.py")  # the copy is the one that ran
    assert [r["code"] for r in runs] == [0] * len(commands), (runs[-1], p.stderr[-2000:])
    # help texts come from the registries (compared without whitespace: help text wraps)
    helps = ["".join(r["out"].split()) for r in runs[:3]]
    assert "throwaway-algo7" in helps[0] and "throwaway-algo" in helps[1]
    assert "throwaway-acq" in helps[2]
    # and the commands take them
    got = json.loads(runs[3]["out"])
    assert got["algo"] == "throwaway-algo" and got["units"] == 7 and got["unit"] == "step"
    q = read_queries(tmp_path / "q1.h5")
    assert q.acquisition == "throwaway-acq" and len(q) == 2 and (q.score >= 0).all()
