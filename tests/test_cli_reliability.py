"""What a person meets at the command line (issue 26): every error is ``oprl: error: ...`` with
exit code 2 (typer's own included), eval on a dataset says what it was given and what it wants,
a task reward gets no D4RL-normalised score, ``info --json`` is strict JSON, and train-policy
shows a live bar with its rate and ETA on stderr (never on stdout)."""

from __future__ import annotations

import json
import re
import os
import signal
import sys

import h5py
import numpy as np
import pytest

from conftest import run_cli


def strict_json(text: str):
    """json.loads that rejects Infinity / NaN (Python's json accepts them; JSON does not)."""
    def bad(token):
        raise ValueError(f"not JSON: {token}")

    return json.loads(text, parse_constant=bad)


@pytest.fixture(scope="module")
def maze(tmp_path_factory):
    """A small maze2d-umaze dataset folder and a 2-iteration AWR policy trained on it."""
    d = tmp_path_factory.mktemp("reliability")
    r = run_cli("collect", "maze2d-umaze", "--steps", "3000", "-o", d / "umaze")
    assert r.code == 0, r.err
    r = run_cli("train-policy", d / "umaze", "--algo", "awr", "--iterations", "2", "-o",
                d / "policy.h5", env={"OPRL_THREADS": "1"})
    assert r.code == 0, r.err
    return d


# ---- errors: one prefix, exit 2 -----------------------------------------------------------------

@pytest.mark.parametrize("args, says", [
    (["eval", "--bogus"], "eval: No such option: --bogus"),
    (["eval", "policy.h5", "--episodes", "abc"], "eval: Invalid value for '--episodes'"),
    (["collect"], "collect: Missing argument 'name'"),
    (["labels", "import"], "labels import: Missing argument 'source'"),
    (["no-such-command"], "No such command 'no-such-command'"),
    (["relabel", "x", "--reward"], "'--reward' requires an argument"),
])
def test_typers_own_errors_read_oprl_error_with_exit_2(cli, args, says):
    r = cli(*args)
    assert r.code == 2, (r.code, r.err)
    lines = r.err.strip().splitlines()
    assert len(lines) == 1, r.err
    assert lines[0].startswith("oprl: error: ") and says in lines[0], lines[0]
    assert "--help" in lines[0] and r.out == ""


def test_a_group_without_its_command_shows_help_then_one_error_line(cli):
    r = cli("labels")
    assert r.code == 2 and r.out == ""
    assert "import" in r.err and "export" in r.err  # the group's help, on stderr
    assert r.err.strip().splitlines()[-1].startswith("oprl: error: no command given")


def test_oprl_errors_keep_their_prefix_and_exit_2(cli, tmp_path):
    r = cli("info", str(tmp_path / "missing.h5"))
    assert r.code == 2 and r.err.startswith("oprl: error: ") and len(r.err.splitlines()) == 1


def test_options_read_from_the_environment(maze, tmp_path):
    """OPRL_<COMMAND>_<OPTION> gives an option's value (the README's docs test runs the
    pipeline small this way); the command line wins."""
    env = {"OPRL_COLLECT_STEPS": "1200"}
    r = run_cli("collect", "maze2d-umaze", "-o", tmp_path / "a", "--json", env=env)
    assert r.code == 0, r.err
    assert json.loads(r.out)["steps"] == 1200
    r = run_cli("collect", "maze2d-umaze", "-o", tmp_path / "b", "--steps", "900", "--json",
                env=env)
    assert r.code == 0, r.err
    assert json.loads(r.out)["steps"] == 900


# ---- eval ---------------------------------------------------------------------------------------

def test_eval_on_a_dataset_says_it_is_a_dataset_and_what_eval_wants(cli, maze):
    for given in (maze / "umaze", maze / "umaze" / "data" / "main_data.hdf5"):
        r = cli("eval", str(given))
        assert r.code == 2, r.err
        lines = r.err.strip().splitlines()
        assert len(lines) == 1, r.err
        assert "is a dataset" in lines[0] and "not a policy" in lines[0], lines[0]
        assert "oprl train-policy" in lines[0] and "--uniform-random" in lines[0], lines[0]
    # the way out it names works
    r = cli("eval", str(maze / "umaze"), "--uniform-random", "-n", "1", "--max-steps", "5",
            "-o", str(maze / "random.eval.h5"), "--json")
    assert r.code == 0, r.err


def test_eval_of_a_task_reward_has_no_d4rl_score(cli, maze):
    r = cli("eval", str(maze / "policy.h5"), "-n", "1", "--max-steps", "20", "--json",
            "-o", str(maze / "gt.eval.h5"))
    assert r.code == 0, r.err
    assert "d4rl_score" in json.loads(r.out)["summary"]  # the dataset's own reward: scored
    assert "D4RL score" in r.err
    r = cli("eval", str(maze / "policy.h5"), "-n", "1", "--max-steps", "20", "--json",
            "--task", "orbit-ccw", "-o", str(maze / "orbit.eval.h5"))
    assert r.code == 0, r.err
    summary = json.loads(r.out)["summary"]
    assert "d4rl_score" not in summary and "revolutions" in summary["behaviour"]
    assert "D4RL" not in r.err


# ---- info --json ----------------------------------------------------------------------------------

def test_info_json_is_strict_json_for_every_file(cli, maze, tmp_path):
    """Every kind, an eval report with an infinite reference and a foreign D4RL-style file
    whose metadata holds inf / nan."""
    d = tmp_path
    assert cli("pool", str(maze / "umaze"), "-o", str(d / "pool.h5"), "--length", "25").code == 0
    assert cli("query", str(d / "pool.h5"), "--acq", "random", "-n", "3",
               "-o", str(d / "q.h5")).code == 0
    assert cli("label", "--oracle", str(d / "q.h5"), "-o", str(d / "lab.h5")).code == 0
    r = cli("fit-reward", str(d / "lab.h5"), "-o", str(d / "rm.h5"), "--members", "2",
            "--epochs", "2")
    assert r.code == 0, r.err
    # an eval report whose paper score divides by an infinite GT return
    r = cli("eval", str(maze / "policy.h5"), "-n", "1", "--max-steps", "5", "--random-return",
            "0", "--gt-return", "inf", "-o", str(d / "inf.eval.h5"))
    assert r.code == 0, r.err
    n = 100
    with h5py.File(d / "foreign.hdf5", "w") as f:
        f["observations"] = np.zeros((n, 3), np.float32)
        f["actions"] = np.zeros((n, 1), np.float32)
        f["rewards"] = np.zeros(n, np.float32)
        f["terminals"] = np.zeros(n, bool)
        f["timeouts"] = np.arange(n) % 50 == 49
        f["metadata/ref_min_score"] = np.float32(-np.inf)
        f["metadata/ref_max_score"] = np.nan
        f["metadata/name"] = b"foreign"
    files = [maze / "umaze", maze / "policy.h5", d / "pool.h5", d / "q.h5", d / "lab.h5",
             d / "rm.h5", d / "inf.eval.h5", d / "foreign.hdf5"]
    for f in files:
        r = cli("info", "--json", str(f))
        assert r.code == 0, (f, r.err)
        obj = strict_json(r.out)
        assert obj["kind"], f
    assert strict_json(cli("info", "--json", str(d / "foreign.hdf5")).out)["ref_min_score"] is None


# ---- train-policy's progress ------------------------------------------------------------------

def test_train_policy_writes_only_the_path_on_stdout_and_stays_quiet_off_a_terminal(maze,
                                                                                   tmp_path):
    r = run_cli("train-policy", maze / "umaze", "--algo", "awr", "--iterations", "3", "-o",
                tmp_path / "p.h5", env={"OPRL_THREADS": "1"})
    assert r.code == 0, r.err
    assert r.out == f"{tmp_path / 'p.h5'}\n"
    # a short run off a terminal: the summary line only (a line every 10 s on long runs)
    said = " ".join(r.err.split())  # rich wraps a long line at 80 columns off a terminal
    assert said.startswith("awr: 3 iterations in ") and said.count("awr:") == 1, r.err


def test_progress_lines_off_a_terminal_give_count_rate_and_eta(monkeypatch):
    from oprl_cli.cli import common

    said = []
    monkeypatch.setattr(common, "log", said.append)
    clock = iter([0.0, 5.0, 11.0, 12.0, 25.0])
    monkeypatch.setattr(common.time, "perf_counter", lambda: next(clock))
    lines = common.ProgressLines("awr", "iteration", every_s=10.0)  # t0 = 0
    lines.enabled = True
    lines(0, 400)      # t = 5: too soon
    lines(100, 400)    # t = 11: a line, 100 iterations in 11 s
    lines(110, 400)    # t = 12: too soon again
    lines(300, 400, "loss=1")  # t = 25
    assert len(said) == 2, said
    assert said[0].startswith("awr: iteration 100/400 (25%), 9.09 iterations/s, ETA 33 s"), said
    assert said[1].endswith("; loss=1") and "300/400" in said[1], said


def test_train_policy_shows_a_live_bar_with_rate_and_eta_on_a_terminal(maze, tmp_path):
    pexpect = pytest.importorskip("pexpect")
    out = tmp_path / "stdout.txt"
    env = dict(os.environ, TERM="xterm-256color", COLUMNS="160", OPRL_THREADS="1",
               PYTHONUNBUFFERED="1")
    cmd = (f"{sys.executable} -m oprl_cli train-policy {maze / 'umaze'} --algo awr "
           f"--iterations 12 -o {tmp_path / 'p.h5'} > {out}")
    c = pexpect.spawn("bash", ["-c", cmd], env=env, encoding="utf-8", timeout=120,
                      dimensions=(40, 160),
                      preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    c.expect(pexpect.EOF)
    c.close()
    screen = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", c.before)  # colours and cursor moves
    assert c.exitstatus == 0, screen
    assert "awr iterations" in screen and "12/12" in screen, screen
    assert re.search(r"\d it/s", screen) and re.search(r"ETA \d+:\d\d:\d\d", screen), screen
    assert out.read_text() == f"{tmp_path / 'p.h5'}\n"  # the bar is on stderr only
