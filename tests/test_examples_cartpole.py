"""examples/cartpole_table.sh --quick: the CartPole table's whole chain at a tiny size."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]


def run_script(name: str, out: Path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PATH=os.pathsep.join([str(Path(sys.executable).parent),
                                                 os.environ.get("PATH", "")]))
    return subprocess.run(["bash", str(ROOT / "examples" / name), *args, "--out", str(out)],
                          capture_output=True, text=True, env=env, timeout=300, cwd=ROOT)


def test_cartpole_table_quick(tmp_path):
    out = tmp_path / "cp"
    p = run_script("cartpole_table.sh", out, "--quick")
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip().splitlines()[-1] == str(out / "table.md")
    t = json.loads((out / "table.json").read_text())
    assert t["sizes"]["seeds"] == 1 and t["sizes"]["queries"] == 4
    (row,) = t["rows"]
    assert row["task"] == "balance" and row["data_episodes"] == 20
    assert row["dataset"] == "cartpole-free-wrapped" and t["sizes"]["wrapped_tasks"] == ["balance"]
    assert (row["algo"], row["length"], row["length_unit"]) == ("iql", 50, "steps")
    assert 0 < row["data_steps"] < 200 and 0 <= row["policy_steps"] <= 200
    assert row["policy_episodes"] == 2 and len(row["policy_units"]) == 1
    assert (row["paper_data"], row["paper_policy"]) == ("23.07", "111.35")
    assert 0 < t["alive_data"]["mean"] < row["data_steps"] + 200
    assert (out / "balance-wrapped" / "seed0" / "policy-iql50.h5").exists()
    md = (out / "table.md").read_text()
    assert "| task | data | policy | offline RL | paper data | paper policy |" in md
    assert "| balance (wrapped theta) |" in md and "| iql 50 steps |" in md and "alive" in md
    # a rerun skips every finished step and writes the same table
    model = out / "balance-wrapped" / "seed0" / "learn" / "reward.h5"
    before = model.stat().st_mtime_ns
    p = run_script("cartpole_table.sh", out, "--quick")
    assert p.returncode == 0, p.stderr[-2000:]
    assert model.stat().st_mtime_ns == before and "learn-reward" not in p.stderr
    assert json.loads((out / "table.json").read_text()) == t


def test_cartpole_table_rejects_an_unknown_option(tmp_path):
    p = run_script("cartpole_table.sh", tmp_path / "x", "--bogus")
    assert p.returncode == 2 and "--bogus" in p.stderr and not (tmp_path / "x").exists()


def test_cartpole_table_rejects_a_bad_algorithm_or_length(tmp_path):
    for args, word in ((("--algo", "cql"), "--algo cql"), (("--iql-steps", "0"), "--iql-steps 0"),
                       (("--iterations", "x"), "--iterations x")):
        p = run_script("cartpole_table.sh", tmp_path / "x", *args)
        assert p.returncode == 2 and word in p.stderr and len(p.stderr.strip().splitlines()) == 1
        assert not (tmp_path / "x").exists()
