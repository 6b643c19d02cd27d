"""What a new user ran into (issue 12 item 6), one test each."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

from conftest import ROOT


def _py(code: str, cwd) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH",
                                                                                   "")]))
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=300)


def test_settotalmass_warning_silenced_where_eval_builds_the_env(tmp_path):
    """`oprl eval --env HalfCheetah-v5` built the env without oprl's MuJoCo warning handler:
    MuJoCo printed its settotalmass deprecation and wrote MUJOCO_LOG.TXT. Other MuJoCo
    warnings still reach stderr."""
    p = _py("""
        from oprl_cli.rl.evaluate import make_env
        env = make_env(env_id="HalfCheetah-v5")
        env.reset(seed=0)
        import mujoco
        mujoco.get_mju_user_warning()("some other warning")
        print("built", env.unwrapped.model.nq)
    """, tmp_path)
    assert p.returncode == 0, p.stderr
    assert "built 9" in p.stdout
    assert "settotalmass" not in p.stderr
    assert "MuJoCo warning: some other warning" in p.stderr
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_learn_reward_batch_size_help_states_fit_rewards_real_default(cli):
    """learn-reward's --batch-size help said fit-reward's default was 32; it is 1. Both
    options now take RewardConfig's default, and the help names no other number."""
    import re

    from oprl_cli.reward.model import RewardConfig

    n = RewardConfig().batch_size
    helps = {}
    for cmd in ("fit-reward", "learn-reward"):
        r = cli(cmd, "--help")
        assert r.code == 0
        helps[cmd] = " ".join(r.out.split())
        m = re.search(r"--batch-size <int> (.*?)\[default: (\d+)\]", helps[cmd])
        assert m and int(m.group(2)) == n, cmd
    text = re.search(r"--batch-size <int> (.*?)\[default", helps["learn-reward"]).group(1)
    assert "fit-reward's default too" in text
    assert not re.search(r"fit-reward's default \(?\d", text)


def test_cited_test_files_exist():
    """formats/README.md and oprl_cli/formats/__init__.py cited tests/test_formats_docs.py,
    which does not exist: every tests/... path cited in the docs and the code must exist."""
    import re

    files = [*ROOT.glob("*.md"), *ROOT.glob("formats/*.md"), *ROOT.glob("examples/*"),
             *ROOT.glob("oprl_cli/**/*.py"), *ROOT.glob("benchmarks/*.py"), ROOT / "Makefile"]
    cited = {}
    for f in files:
        if f.is_file():
            for m in re.finditer(r"tests/[\w/]+\.py", f.read_text(errors="replace")):
                cited.setdefault(m.group(0), f.relative_to(ROOT))
    assert "tests/test_docs_drift.py" in cited
    missing = {c: str(f) for c, f in cited.items() if not (ROOT / c).exists()}
    assert not missing, missing
