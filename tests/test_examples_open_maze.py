"""examples/open_maze_shapes.sh --quick: the open-maze shapes chain (collect -> learn-reward
with the task's oracle -> relabel -> train-policy -> eval --task) and its table."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "examples" / "open_maze_shapes.sh"


def _run(*args, env=None):
    bindir = str(Path(sys.executable).parent)
    e = dict(os.environ, PATH=bindir + os.pathsep + os.environ.get("PATH", ""), **(env or {}))
    e.pop("OPRL", None)
    return subprocess.run(["bash", str(SCRIPT), *map(str, args)], capture_output=True,
                          text=True, env=e, timeout=600)


def test_open_maze_shapes_quick(tmp_path):
    out = tmp_path / "shapes"
    p = _run("--quick", "--out", out)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.strip().splitlines()
    assert lines == [str(out / "table.md")]  # stdout carries only the table's path
    table = (out / "table.md").read_text()
    rows = [r for r in table.splitlines() if r.startswith("| ") and not r.startswith("| task")]
    # the quick size: orbit-ccw, its own reward and the learned one, 1 seed
    assert [r.split(" | ")[:3] for r in rows] == [["| orbit-ccw", "task", "0"],
                                                  ["| orbit-ccw", "learned", "0"]]
    for task, kind in (("orbit-ccw", "task"), ("orbit-ccw", "learned")):
        rep = json.loads((out / task / f"{kind}-s0.eval.json").read_text())
        assert rep["reward"] == f"task:{task}" and rep["episode_steps"] == 300
        beh = rep["summary"]["behaviour"]
        row = next(r for r in rows if r.startswith(f"| {task} | {kind} |"))
        for name, v in beh.items():  # every metric of the report, with its value, in the row
            assert f"{name} {v['mean']:.3f}" in row.split(" | ")[5]
        ret = float(row.split(" | ")[3])
        assert abs(ret - rep["summary"]["return"]["mean"]) <= 1e-3 * max(1.0, abs(ret))
    assert set(json.loads((out / "orbit-ccw" / "task-s0.eval.json").read_text())
               ["summary"]["behaviour"]) == {"revolutions", "revolutions_last100"}
    # the picture: a PNG, linked from the table
    png = out / "orbit-ccw" / "map-s0.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "(orbit-ccw/map-s0.png)" in table
    # the learned reward came from the task's oracle: 3 initial + 2 active answers
    summary = json.loads((out / "orbit-ccw" / "learn-s0" / "summary.json").read_text())
    assert summary["teacher"].startswith("oracle:orbit-ccw") and summary["labels"] == 5
    learned_row = next(r for r in rows if r.startswith("| orbit-ccw | learned |"))
    assert learned_row.split(" | ")[4] == f"5 / {summary['final_heldout_accuracy']:.3f}"
    assert next(r for r in rows if r.startswith("| orbit-ccw | task |")).split(" | ")[4] == "-"
    # a rerun skips every finished step and writes the same table
    before = {f: f.stat().st_mtime_ns for f in out.rglob("*.h5")}
    p2 = _run("--quick", "--out", out)
    assert p2.returncode == 0, p2.stderr
    assert {f: f.stat().st_mtime_ns for f in out.rglob("*.h5")} == before
    assert (out / "table.md").read_text() == table


def test_open_maze_shapes_rejects_an_unknown_flag(tmp_path):
    p = _run("--bogus", "--out", tmp_path)
    assert p.returncode == 2
    assert "unknown argument '--bogus'" in p.stderr


def test_open_maze_shapes_names_another_schedules_outputs_after_it(tmp_path):
    out = tmp_path / "shapes"
    p = _run("--quick", "--out", out, "--rounds", "1", "--per-round", "2")
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines() == [str(out / "table-3+1x2.md")]
    d = out / "orbit-ccw"
    summary = json.loads((d / "learn-s0-3+1x2" / "summary.json").read_text())
    assert summary["labels"] == 3 + 1 * 2 and (summary["rounds"], summary["per_round"]) == (1, 2)
    assert [h["labels"] for h in summary["history"]] == [3, 5]
    for f in ("learned-s0-3+1x2.policy.h5", "learned-s0-3+1x2.eval.json", "map-s0-3+1x2.png",
              "task-s0.eval.json"):
        assert (d / f).exists(), f
    # the default schedule's names are left alone: nothing of rounds of 1 was made
    assert not (d / "learn-s0").exists() and not (d / "learned-s0.policy.h5").exists()
    table = (out / "table-3+1x2.md").read_text()
    assert "5 oracle answers" in table and "3 random + 1 rounds of 2 active" in table
    learned_row = next(r for r in table.splitlines() if r.startswith("| orbit-ccw | learned |"))
    assert learned_row.split(" | ")[4] == f"5 / {summary['final_heldout_accuracy']:.3f}"
    assert "(orbit-ccw/map-s0-3+1x2.png)" in table
    # another schedule in rounds of 1 is keyed too: it neither reuses nor touches the above
    before = {f: f.stat().st_mtime_ns for f in out.rglob("*3+1x2*")}
    p2 = _run("--quick", "--out", out, "--rounds", "1")
    assert p2.returncode == 0, p2.stderr
    assert p2.stdout.strip().splitlines() == [str(out / "table-3+1.md")]
    s2 = json.loads((d / "learn-s0-3+1" / "summary.json").read_text())
    assert s2["labels"] == 4 and [h["labels"] for h in s2["history"]] == [3, 4]
    assert (d / "learned-s0-3+1.eval.json").exists()
    assert {f: f.stat().st_mtime_ns for f in out.rglob("*3+1x2*")} == before
    assert not (d / "learn-s0").exists()


def test_open_maze_shapes_rejects_a_bad_per_round(tmp_path):
    p = _run("--quick", "--out", tmp_path, "--per-round", "0")
    assert p.returncode == 2 and p.stdout == ""
    assert "--per-round must be a positive whole number" in p.stderr
