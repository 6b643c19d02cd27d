"""examples/constrained_maze.sh --quick: the constrained-maze chain at a tiny size."""

from __future__ import annotations

import json

import numpy as np
from PIL import Image

from oprl_cli.formats.labels import read_labels
from oprl_cli.formats.policy import read_policy
from test_examples_cartpole import run_script


def test_constrained_maze_quick(tmp_path):
    out = tmp_path / "cm"
    p = run_script("constrained_maze.sh", out, "--quick")
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip().splitlines()[-1] == str(out / "table.md")
    t = json.loads((out / "table.json").read_text())
    assert [r["policy"] for r in t["rows"]] == ["learnt reward (constrained)",
                                                "true task reward (medium-constrained)",
                                                "GT reward (maze-dense)"]
    for r in t["rows"]:
        assert 0 <= r["success"] <= 1 and 0 <= r["region_share"] <= 1
        assert r["units"] == 1 and r["episodes_per_unit"] == 2
        assert r["final_distance"] >= 0
    assert 0 <= t["data"]["region_share"] <= 1 and t["data"]["episodes"] >= 1
    assert t["sizes"]["queries"] == 4 and t["sizes"]["dataset_steps"] == 3000
    assert t["sizes"]["algo"] == "awr" and t["sizes"]["length_unit"] == "iterations"
    assert t["sizes"]["per_round"] == 1
    md = (out / "table.md").read_text()
    assert "share of steps in the region" in md and "GT reward (maze-dense)" in md
    # the picture: two panels (learnt, true) and one rollout per policy and episode; its name
    # carries the sizes (queries, algorithm and length), so other sizes do not reuse it
    (png,) = out.glob("reward-map-seed0-*.png")
    assert png.name == "reward-map-seed0-3+1-awr1.png" and png.name in md
    info = json.loads(png.with_suffix(".json").read_text())
    assert [pn["title"].split(" ")[0] for pn in info["panels"]] == ["learned", "true"]
    assert len(info["rollouts"]) == 9 and {r["steps"] for r in info["rollouts"]} == {60}
    assert len({r["policy"] for r in info["rollouts"]}) == 3
    img = np.asarray(Image.open(png).convert("RGB"))
    assert img.shape == (info["height"], info["width"], 3) and info["width"] > 2 * 300
    # the true panel shows the region's penalty: its minimum is below the goal reward's
    assert info["panels"][1]["min"] < -0.5 < 0 < info["panels"][1]["max"]


def test_constrained_maze_quick_snippet_steps(tmp_path):
    """--snippet-steps sets the pool's snippet length, and its outputs get a key of their own."""
    from oprl_cli.formats.pool import read_pool

    out = tmp_path / "cm"
    p = run_script("constrained_maze.sh", out, "--quick", "--snippet-steps", "20")
    assert p.returncode == 0, p.stderr[-2000:]
    t = json.loads((out / "table.json").read_text())
    assert t["sizes"]["snippet_steps"] == 20
    assert "snippets of 20 steps" in (out / "table.md").read_text()
    learn = out / "seed0" / "learn-3+1-len20"
    pool = read_pool(learn / "pool.h5")
    assert pool.snippet_length == 20 and set(pool.lengths.tolist()) == {20}
    assert not (out / "seed0" / "learn-3+1").exists()
    assert (out / "reward-map-seed0-3+1-len20-awr1.png").exists()


def test_constrained_maze_rejects_a_bad_snippet_length(tmp_path):
    p = run_script("constrained_maze.sh", tmp_path / "cm", "--quick", "--snippet-steps", "0")
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == [
        "constrained_maze.sh: --snippet-steps must be a positive whole number of steps, not '0'"]
    assert not (tmp_path / "cm").exists()


def test_constrained_maze_quick_in_the_setting_that_meets_the_must_show(tmp_path):
    """RESULTS.md section 4's IQL setting (--per-round, --snippet-steps, --algo iql, --hidden) at
    --quick size: every policy is IQL with the given networks, and the outputs carry the key."""
    out = tmp_path / "cm"
    p = run_script("constrained_maze.sh", out, "--quick", "--per-round", "2",
                   "--snippet-steps", "20", "--algo", "iql", "--hidden", "16,16")
    assert p.returncode == 0, p.stderr[-2000:]
    t = json.loads((out / "table.json").read_text())
    assert {k: t["sizes"][k] for k in (
        "algo", "length", "length_unit", "hidden", "per_round", "snippet_steps", "queries")} == {
        "algo": "iql", "length": 20, "length_unit": "steps", "hidden": "16,16", "per_round": 2,
        "snippet_steps": 20, "queries": 5}
    md = (out / "table.md").read_text()
    assert "IQL 20 steps (hidden 16,16)" in md and "1 x 2 ensem-dis" in md
    tag = "iql20-h16,16"
    policies = [out / "seed0" / f"constrained-3+1x2-len20-{tag}.policy.h5",
                out / "seed0" / f"task-{tag}.policy.h5", out / "seed0" / f"gt-{tag}.policy.h5"]
    for path in policies:
        assert read_policy(path).config["hidden"] == [16, 16], path
    assert (out / f"reward-map-seed0-3+1x2-len20-{tag}.png").exists()
    assert len(read_labels(out / "seed0" / "learn-3+1x2-len20" / "labels.h5")) == 5
