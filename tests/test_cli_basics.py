"""Entry point behaviour: version, help, usage errors, SIGPIPE."""

from __future__ import annotations

import subprocess
import sys

from oprl_cli import __version__

from conftest import run_cli


def test_version(cli):
    r = cli("--version")
    assert r.code == 0 and r.out.strip() == f"oprl {__version__}"


def test_help_lists_commands(cli):
    r = cli("--help")
    assert r.code == 0 and "info" in r.out


def test_unknown_command_one_line_exit_2(cli):
    r = cli("no-such-command")
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1


def test_bad_option_one_line_exit_2(cli):
    r = cli("info", "--no-such-option")
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1 and "no-such-option" in r.err


def test_no_input_on_a_terminal_is_an_error(tmp_path):
    # stdin from /dev/null: nothing arrives
    r = run_cli("info", input="")
    assert r.code == 2 and "stdin" in r.err and len(r.err.strip().splitlines()) == 1


def test_sigpipe_is_quiet(tmp_path):
    # `oprl --help | head -c1` must not print a BrokenPipe traceback
    p = subprocess.run(f"{sys.executable} -m oprl_cli --help | head -c 1 >/dev/null",
                       shell=True, capture_output=True, text=True)
    assert "Traceback" not in p.stderr and "BrokenPipe" not in p.stderr
