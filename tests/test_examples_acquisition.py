"""examples/acquisition_bench.sh --quick: the acquisition benchmark's whole chain (collect, the
in-process learn-reward runs of benchmarks/acquisition_table.py, `oprl table` with rliable's
statistics) runs and writes every acquisition's curve, its tie counts and its statistics."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytest.importorskip("rliable.library", reason="rliable (pip install 'oprl[stats]') is needed")


def test_acquisition_bench_quick(tmp_path):
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["PYTHON"] = sys.executable
    out = tmp_path / "b"
    p = subprocess.run(["bash", str(ROOT / "examples" / "acquisition_bench.sh"), "--quick",
                        "--out", str(out)], capture_output=True, text=True, env=env,
                       timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.strip() == str(out / "tables" / "tables.md")
    rows = json.loads((out / "tables" / "accuracy.json").read_text())["rows"]
    assert [r["acquisition"] for r in rows] == ["random", "ensem-dis/soft", "ensem-kcenter",
                                                "random~dropout"]
    for r in rows:
        assert r["seeds"] == [0, 1] and [pt["labels"] for pt in r["points"]] == [4, 6, 8]
        assert all(0 <= pt["mean"] <= 1 and math.isfinite(pt["boot"]["iqm"])
                   for pt in r["points"])
        if r["acquisition"] != "random":
            assert 0 <= r["vs_random"]["poi"] <= 1 and r["vs_random"]["paired"]["n"] == 2
    # every active round's ties are in the run's summary; soft leaves at most a few
    s = json.loads((out / "runs" / "maze2d-umaze" / "ensem-dis@soft-seed0" /
                    "summary.json").read_text())
    assert s["tie_break"] == "soft"
    for h in s["history"][1:]:
        assert h["search"]["top_ties"] >= h["search"]["top_ties_after"] >= 1
    # random queries on a dropout model are their own row, compared with (not merged into) Random
    d = json.loads((out / "runs" / "maze2d-umaze" / "random~dropout-seed0" /
                    "summary.json").read_text())
    assert d["acquisition"] == "random" and d["reward_config"]["kind"] == "dropout"
    md = (out / "tables" / "accuracy.md").read_text()
    assert "P(improvement over Random)" in md and "Random (dropout model) (n=2)" in md
    # a second run finds every run done (resume) and rebuilds only the tables
    p2 = subprocess.run(["bash", str(ROOT / "examples" / "acquisition_bench.sh"), "--quick",
                         "--out", str(out)], capture_output=True, text=True, env=env,
                        timeout=600)
    assert p2.returncode == 0, p2.stderr[-3000:]
    assert "(0 s)" in p2.stderr
