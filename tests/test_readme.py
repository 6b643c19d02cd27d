"""The README runs as written: every command of its pipeline block (the interactive one through
a pseudo-terminal, answered like a person would) and then its Python API snippet, in a temp
folder, at small sizes given through ``OPRL_<COMMAND>_<OPTION>`` environment variables (every
option reads one; oprl_cli/cli/__init__.py). Nothing in the README's text is changed here."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest


README = Path(__file__).resolve().parents[1] / "README.md"
BIN = str(Path(sys.executable).parent)  # where `oprl` is installed


def section(title: str) -> str:
    text = README.read_text()
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## )", text, re.S | re.M)
    assert m, f"README has no section '## {title}'"
    return m.group(1)


def blocks(title: str, lang: str) -> list[str]:
    return re.findall(rf"^```{lang}\n(.*?)^```", section(title), re.S | re.M)


def commands(block: str) -> list[str]:
    """The block's commands: continuation lines joined, comments and blank lines dropped (a
    trailing comment stays: bash reads it as the comment it is)."""
    joined = re.sub(r"\\\n\s*", " ", block)
    return [ln.strip() for ln in joined.splitlines()
            if ln.strip() and not ln.strip().startswith("#")]


def small_env() -> dict:
    """Small sizes for the README's commands (the same under OPRL_SLOW=1: the point is that the
    commands run as written, not how well they learn; `make demo` and examples/ run larger)."""
    env = dict(os.environ, PATH=BIN + os.pathsep + os.environ.get("PATH", ""), TERM="dumb",
               OPRL_IMAGES="none", OPRL_THREADS="1", PYTHONUNBUFFERED="1")
    for k in ("KITTY_WINDOW_ID", "TERM_PROGRAM", "LC_TERMINAL", "COLORTERM", "TMUX",
              "WEZTERM_EXECUTABLE", "OPRL_TTY"):
        env.pop(k, None)
    env.update(OPRL_COLLECT_STEPS="3000", OPRL_POOL_SNIPPETS="40", OPRL_POOL_PAIRS="200",
               OPRL_POOL_HELDOUT="20", OPRL_FIT_REWARD_EPOCHS="3", OPRL_FIT_REWARD_MEMBERS="2",
               OPRL_TRAIN_POLICY_ITERATIONS="3", OPRL_EVAL_MAX_STEPS="30",
               OPRL_DEGRADATION_ITERATIONS="2", OPRL_DEGRADATION_EVAL_EPISODES="1",
               OPRL_DEGRADATION_MAX_STEPS="30")
    return env


def run_shell(cmd: str, cwd: Path, env: dict) -> str:
    p = subprocess.run(["bash", "-o", "pipefail", "-c", cmd], cwd=cwd, env=env,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, f"README command failed ({p.returncode}): {cmd}\n{p.stderr}"
    return p.stdout


def run_interactive(cmd: str, cwd: Path, env: dict) -> str:
    """The prompt, through a pty: answer every pair it asks with A."""
    pexpect = pytest.importorskip("pexpect")
    c = pexpect.spawn("bash", ["-o", "pipefail", "-c", cmd], cwd=str(cwd), env=env,
                      encoding="utf-8", timeout=120, dimensions=(40, 160),
                      preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    asked = 0
    while True:
        i = c.expect([r"pair (\d+) of (\d+)", pexpect.EOF])
        if i == 1:
            break
        asked += 1
        c.expect(r"answer \[")
        c.send("a")
    out = c.before
    c.close()
    assert c.exitstatus == 0, f"README command failed ({c.exitstatus}): {cmd}\n{out}"
    assert asked > 0, f"the prompt asked nothing: {cmd}\n{out}"
    return out


def pairs_of(x) -> set:
    """The (start_a, start_b, length) snippet pairs of labels or queries."""
    return {(int(a), int(b), int(n)) for a, b, n in zip(x.start_a, x.start_b, x.length)}


@pytest.mark.slow  # about 45 s: 14 oprl processes, one of them answered through a pty
def test_the_readme_pipeline_and_python_api_run_as_written(tmp_path):
    from oprl_cli.formats.labels import read_labels
    from oprl_cli.formats.queries import read_queries

    env = small_env()
    (shell,) = blocks("The pipeline", "sh")
    cmds = commands(shell)
    assert any("--interactive" in c for c in cmds) and len(cmds) >= 6, cmds
    labels = tmp_path / "umaze.labels.h5"
    before = None
    for cmd in cmds:
        if "--interactive" in cmd:
            before = read_labels(labels)
            run_interactive(cmd, tmp_path, env)
            after = read_labels(labels)
            # the person's answers continue the oracle's labels file, ask no pair twice, and
            # the model relabel reads was refitted on all of them
            assert len(after) > len(before), (len(before), len(after))
            assert pairs_of(before) <= pairs_of(after)
            assert len(pairs_of(after)) == len(after), "a pair was asked twice"
            assert sum(t.startswith("human") for t in after.teacher) == \
                len(after) - len(before)
        else:
            run_shell(cmd, tmp_path, env)
    assert before is not None
    for made in ("umaze", "umaze.pool.h5", "umaze.reward.h5", "umaze-learned", "policy.h5",
                 "policy.eval.h5", "umaze.degradation.json"):
        assert (tmp_path / made).exists(), made

    # the Python API snippet, in the same folder (it reads the dataset the pipeline made)
    (snippet,) = blocks("Python API", "python")
    report = "\nimport json; print(json.dumps([str(q0.path), str(q1.path)]))\n"  # after it
    p = subprocess.run([sys.executable, "-c", snippet + report], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    api_labels = read_labels(tmp_path / "labels.h5")
    assert len(api_labels) == 10 and (tmp_path / "reward.h5").exists()
    q0_path, q1_path = json.loads(p.stdout.strip().splitlines()[-1])
    assert pairs_of(read_queries(tmp_path / q0_path)) == pairs_of(api_labels)
    q1 = read_queries(tmp_path / q1_path)
    assert len(q1) == 10
    assert not pairs_of(q1) & pairs_of(api_labels), "q1 asked an answered pair"


def test_the_readme_promises_what_eval_prints(tmp_path):
    """The README's eval row names the options the paper's score needs; with them eval prints
    that score, without them it does not."""
    row = next(ln for ln in section("The pipeline").splitlines() if ln.startswith("| `oprl eval"))
    assert "--random-return" in row and "--gt-return" in row, row
    from conftest import run_cli

    assert run_cli("collect", "maze2d-umaze", "--steps", "1500", "-o", tmp_path / "d").code == 0
    r = run_cli("eval", tmp_path / "d", "--uniform-random", "-n", "1", "--max-steps", "10",
                "--json", "-o", tmp_path / "a.h5")
    assert r.code == 0, r.err
    s = json.loads(r.out)["summary"]
    assert "score" not in s and "d4rl_score" in s
    r = run_cli("eval", tmp_path / "d", "--uniform-random", "-n", "1", "--max-steps", "10",
                "--random-return", "0", "--gt-return", "10", "--json", "-o", tmp_path / "b.h5")
    assert r.code == 0, r.err
    s = json.loads(r.out)["summary"]
    np.testing.assert_allclose(s["score"]["mean"], 10 * s["return"]["mean"])
