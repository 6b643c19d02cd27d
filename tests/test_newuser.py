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
        from oprl_cli.envs.make import make_env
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


def test_second_label_session_on_one_labels_file_refuses(tmp_path):
    """Two `oprl label` sessions on one labels file: the second stops at once with one line
    (an OS lock on labels.h5.lock); a lock left by a killed session does not block."""
    import signal
    import time

    from conftest import run_cli
    from oprl_cli.formats.labels import read_labels
    from oprl_cli.locking import lock_path
    from reward_helpers import write_synthetic

    data = write_synthetic(tmp_path / "data.h5", n_episodes=12, mean_len=120)
    pool, q, lab = tmp_path / "pool.h5", tmp_path / "q.h5", tmp_path / "labels.h5"
    assert run_cli("pool", data, "-o", pool, "--snippets", "30", "--pairs", "60").code == 0
    assert run_cli("query", pool, "--acq", "random", "-n", "4", "-o", q).code == 0
    env = dict(os.environ, OPRL_TTY="none", PYTHONPATH=str(ROOT))
    holder = subprocess.Popen([sys.executable, "-m", "oprl_cli", "label", "--interactive",
                               "--oracle", "--think-s", "120", q, "-o", lab], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while not lock_path(lab).exists() and time.monotonic() - t0 < 120:
            assert holder.poll() is None, holder.stderr.read()
            time.sleep(0.2)
        time.sleep(0.5)  # the holder writes its note right after taking the lock
        for args in (("label", "--oracle", q, "-o", lab),
                     ("label", "--interactive", "--oracle", q, "-o", lab)):
            r = run_cli(*args, env={"OPRL_TTY": "none"})
            assert r.code == 2, r.err
            assert len(r.err.strip().splitlines()) == 1
            assert "another oprl session is writing this labels file" in r.err
            assert f"pid {holder.pid}" in r.err
        assert holder.poll() is None  # the first session was not disturbed
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(30)
    assert lock_path(lab).exists()  # left behind by the killed session: stale, not binding
    r = run_cli("label", "--oracle", q, "-o", lab)
    assert r.code == 0, r.err
    assert len(read_labels(lab)) == 4
    assert not lock_path(lab).exists()  # removed when a session ends normally


def test_file_lock_in_one_process(tmp_path):
    from oprl_cli.errors import OprlError
    from oprl_cli.locking import file_lock, lock_path

    p = tmp_path / "x.h5"
    with file_lock(p):
        assert lock_path(p).exists()
        try:
            with file_lock(p):
                raise AssertionError("a second lock was granted")
        except OprlError as e:
            assert f"pid {os.getpid()}" in str(e)
    assert not lock_path(p).exists()
    with file_lock(p):  # free again
        pass
