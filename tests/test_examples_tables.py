"""examples/oprl_table.sh and examples/degradation_table.sh at their --quick size: the whole
chain of real commands runs and `oprl table` writes every row and column with finite numbers."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_example(name: str, out: Path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    return subprocess.run(["bash", str(ROOT / "examples" / name), "--quick", "--out", str(out),
                           *args], capture_output=True, text=True, env=env, timeout=600)


def finite(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def test_oprl_table_quick(tmp_path):
    out = tmp_path / "oprl"
    p = run_example("oprl_table.sh", out)
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.strip() == str(out / "tables" / "tables.md")
    t = out / "tables"
    data = json.loads((t / "oprl.json").read_text())
    assert data["acquisitions"] == ["random", "ensem-dis"]
    (row,) = data["rows"]
    assert row["dataset"] == "maze2d-umaze" and row["labels"] == 5 + 2
    assert finite(row["random_return"]) and finite(row["gt_return"])
    for acq in ("random", "ensem-dis"):
        c = row["cells"][acq]
        assert c["n"] == 1 and c["seeds"] == [0] and finite(c["mean"])
        # the score is the report's: 100 (R - R_random) / (R_GT - R_random)
        (ret,) = c["returns"]
        want = 100 * (ret - row["random_return"]) / (row["gt_return"] - row["random_return"])
        assert math.isclose(c["mean"], want, rel_tol=1e-9, abs_tol=1e-9)
    md = (t / "oprl.md").read_text()
    assert "| Dataset | Labels | Random | EnsemDis |" in md and "| maze2d-umaze |" in md
    acc = json.loads((t / "accuracy.json").read_text())["rows"]
    assert [a["acquisition"] for a in acc] == ["random", "ensem-dis"]
    for a in acc:
        assert [pt["labels"] for pt in a["points"]] == [5, 6, 7]
        assert all(finite(pt["mean"]) and 0 <= pt["mean"] <= 1 for pt in a["points"])
    with open(t / "accuracy.csv") as f:
        assert len(list(csv.DictReader(f))) == 2 * 3
    assert (t / "accuracy-maze2d-umaze.png").stat().st_size > 1000
    # a second run finds every step done and only rebuilds the table
    p2 = run_example("oprl_table.sh", out)
    assert p2.returncode == 0, p2.stderr[-3000:]
    assert "have " in p2.stderr and "learn-reward:" not in p2.stderr
    assert json.loads((t / "oprl.json").read_text())["rows"] == data["rows"]
    # other sizes in the same folder are refused (they would mix results)
    p3 = run_example("oprl_table.sh", out, "--iterations", "3")
    assert p3.returncode == 2 and "other sizes" in p3.stderr
    # more seeds for the same folder: only seed 1 is trained, and the table reports both
    p4 = run_example("oprl_table.sh", out, "--seeds", "1-1")
    assert p4.returncode == 0, p4.stderr[-3000:]
    assert "maze2d-umaze seed 0" not in p4.stderr and "maze2d-umaze seed 1" in p4.stderr
    ref0 = out / "maze2d-umaze" / "random-eval-seeds0-0.h5"
    ref1 = out / "maze2d-umaze" / "random-eval-seeds1-1.h5"
    assert ref0.exists() and ref1.exists()
    (row4,) = json.loads((t / "oprl.json").read_text())["rows"]
    for acq in ("random", "ensem-dis"):
        c = row4["cells"][acq]
        assert c["n"] == 2 and c["seeds"] == [0, 1]
        # seed 0 keeps its score; seed 1's is against the reference of its own run
        assert math.isclose(c["values"][0], row["cells"][acq]["values"][0], rel_tol=1e-9)
    # a run with fewer acquisitions leaves the others' reports alone
    p5 = run_example("oprl_table.sh", out, "--seeds", "1-1", "--acqs", "random")
    assert p5.returncode == 0, p5.stderr[-3000:]
    assert "learn-reward:" not in p5.stderr and "evaluate" not in p5.stderr
    row5 = json.loads((t / "oprl.json").read_text())["rows"][0]
    assert row5["cells"]["ensem-dis"]["seeds"] == [0, 1]
    assert row5["cells"]["random"]["seeds"] == [0, 1]
    bad = run_example("oprl_table.sh", out, "--seeds", "2-1")
    assert bad.returncode == 2 and "--seeds must be" in bad.stderr


def test_degradation_table_quick(tmp_path):
    out = tmp_path / "deg"
    p = run_example("degradation_table.sh", out)
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.strip() == str(out / "tables" / "tables.md")
    rows = json.loads((out / "tables" / "degradation.json").read_text())["rows"]
    assert [(r["dataset"], r["algo"]) for r in rows] == [("maze2d-umaze", "awr"),
                                                         ("maze2d-umaze", "iql")]
    for r in rows:
        for c in ("gt", "avg", "zero", "random"):
            assert finite(r[c]["mean"]), (r["algo"], c)
        assert finite(r["degradation_pct"]) and 0 <= r["degradation_pct"] <= 100
    md = (out / "tables" / "degradation.md").read_text()
    assert "| maze2d-umaze | AWR |" in md and "| maze2d-umaze | IQL |" in md
    assert "| Task | Algo | GT | Avg | Zero | Random | Degr. % (range) | Degr. % (abs(GT)) |" in md


def test_oprl_table_quick_iql(tmp_path):
    """--algo iql trains every policy (the GT-reward reference too) with IQL, keeps its sizes
    apart from AWR's, and refuses AWR's length option."""
    out = tmp_path / "oprl-iql"
    p = run_example("oprl_table.sh", out, "--algo", "iql", "--acqs", "ensem-dis")
    assert p.returncode == 0, p.stderr[-3000:]
    assert "IQL 20 steps" in p.stderr
    assert "algo=iql iql_steps=20" in (out / "sizes.txt").read_text()
    d = out / "maze2d-umaze"
    for pol in (d / "gt" / "seed0" / "policy.h5", d / "ensem-dis" / "seed0" / "policy.h5"):
        info = subprocess.run([str(Path(sys.executable).parent / "oprl"), "info", str(pol),
                               "--json"], capture_output=True, text=True, timeout=120)
        assert info.returncode == 0, info.stderr[-2000:]
        assert json.loads(info.stdout)["algo"] == "iql"
    (row,) = json.loads((out / "tables" / "oprl.json").read_text())["rows"]
    assert finite(row["gt_return"]) and finite(row["cells"]["ensem-dis"]["mean"])
    bad = run_example("oprl_table.sh", tmp_path / "x", "--algo", "iql", "--iterations", "3")
    assert bad.returncode == 2 and "--iterations is AWR's" in bad.stderr
    bad = run_example("oprl_table.sh", tmp_path / "y", "--algo", "cql")
    assert bad.returncode == 2 and "--algo must be awr or iql" in bad.stderr
    bad = run_example("oprl_table.sh", tmp_path / "z", "--algo", "iql", "--iql-steps", "x")
    assert bad.returncode == 2 and "--iql-steps must be an integer" in bad.stderr
