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
    """`oprl info --json FILE | head -c 1`: oprl writes far more than a pipe buffer (64 KiB), so
    it is still writing when head exits; it must end quietly (killed by SIGPIPE, status 141),
    with no BrokenPipe traceback."""
    from oprl_cli.formats.common import Provenance
    from oprl_cli.formats.dataset import write_dataset
    from rl_fixtures import bandit

    p = tmp_path / "d.h5"
    prov = Provenance.make(command="oprl collect " + " ".join(f"--opt{i}" for i in range(40_000)))
    write_dataset(bandit(T=20), p, prov)
    full = run_cli("info", "--json", p)
    assert full.code == 0 and len(full.out) > 4 * 65536, len(full.out)
    py = sys.executable
    p2 = subprocess.run(["bash", "-c", f'"{py}" -m oprl_cli info --json "{p}" | head -c 1 '
                         '>/dev/null; echo "${PIPESTATUS[0]}"'],
                        capture_output=True, text=True, timeout=300)
    assert "Traceback" not in p2.stderr and "BrokenPipe" not in p2.stderr, p2.stderr
    assert "Exception ignored" not in p2.stderr, p2.stderr
    assert "error" not in p2.stderr, p2.stderr
    assert p2.stdout.strip() == "141", p2.stdout  # 128 + SIGPIPE


def test_no_importorskip_of_oprl_modules():
    """An import error in oprl's own code must fail the suite, not skip tests."""
    import re
    from pathlib import Path

    bad = [f"{f.name}:{i}" for f in sorted(Path(__file__).parent.glob("*.py"))
           for i, line in enumerate(f.read_text().splitlines(), 1)
           if re.search(r"importorskip\(\s*[\"']oprl", line)]
    assert not bad, bad
