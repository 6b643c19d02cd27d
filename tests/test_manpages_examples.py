"""Man pages: EXAMPLES per command (from the examples --help shows), reachable after the
README's editable set-up (`oprl man COMMAND`, and `man` through the venv's share/man)."""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

from oprl_cli.cli import manpage
from oprl_cli.cli.examples import EXAMPLES

ROOT = Path(__file__).resolve().parents[1]


def test_every_command_has_examples_in_help_and_man(cli):
    group = manpage._root_group()
    pages = manpage.render_all()
    for name in group.commands:
        assert EXAMPLES.get(name), f"{name} has no examples"
        page = pages[f"oprl-{name}.1"]
        assert ".SH EXAMPLES" in page
        r = cli(name, "--help")
        assert r.code == 0
        assert "Examples:" in r.out
        for what, line in EXAMPLES[name]:
            assert line in r.out  # kept on one line (not re-wrapped)
            assert manpage._esc(line) in page


def test_examples_parse_with_the_real_options():
    """Every example line is a valid command line of the CLI as it is now."""
    from typer._click import Context

    group = manpage._root_group()
    n = 0
    for name, exs in EXAMPLES.items():
        for _, line in exs:
            for part in line.split("|"):
                words = shlex.split(part.split(">")[0])
                assert words[0] == "oprl", line
                cmd = group.commands[words[1]]
                cmd.make_context(words[1], words[2:], parent=Context(group, info_name="oprl"))
                n += 1
    assert n >= 25
    with pytest.raises(Exception):  # the check can fail: an option that does not exist
        group.commands["pool"].make_context("pool", ["umaze", "--no-such-option"],
                                            parent=Context(group, info_name="oprl"))


def test_oprl_man_shows_a_page(cli):
    r = cli("man", "query")
    assert r.code == 0, r.err
    text = " ".join(r.out.split())
    assert "EXAMPLES" in text and "oprl query pool.h5 --acq random -n 5 -o q0.h5" in text
    assert "--acq" in text and "OPTIONS" in text
    r = cli("man", "query", "--roff")
    assert r.code == 0 and r.out == (ROOT / "man" / "oprl-query.1").read_text()
    r = cli("man")
    assert r.code == 0 and "COMMANDS" in r.out
    r = cli("man", "no-such-command")
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1 and "query" in r.err


def test_plain_text_fallback_without_man():
    from oprl_cli.cli.man import plain_text

    t = plain_text(manpage.render_all()["oprl-pool.1"])
    assert "EXAMPLES" in t and "oprl pool umaze -o pool.h5" in t and ".SH" not in t


@pytest.mark.skipif(not (shutil.which("make") and shutil.which("man")),
                    reason="needs make and man-db")
def test_man_finds_pages_after_the_editable_set_up(tmp_path):
    """The Makefile's set-up links the pages into the venv's share/man/man1; man finds them
    through PATH (man-db maps <dir>/bin to <dir>/share/man), no MANPATH needed."""
    venv = tmp_path / "venv"
    (venv / "bin").mkdir(parents=True)
    p = subprocess.run(["make", "--no-print-directory", "-C", str(ROOT), "man-install",
                        f"VENV={venv}"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    linked = sorted(x.name for x in (venv / "share" / "man" / "man1").iterdir())
    assert linked == sorted(x.name for x in (ROOT / "man").glob("*.1"))
    env = {k: v for k, v in os.environ.items() if k != "MANPATH"}
    env["PATH"] = f"{venv / 'bin'}:/usr/bin:/bin"
    p = subprocess.run(["man", "-w", "oprl-query"], capture_output=True, text=True, env=env,
                       cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert Path(p.stdout.strip()).resolve() == (ROOT / "man" / "oprl-query.1").resolve()
    env["PATH"] = "/usr/bin:/bin"  # without the venv on PATH: not found (the bug's situation)
    p = subprocess.run(["man", "-w", "oprl-query"], capture_output=True, text=True, env=env,
                       cwd=tmp_path)
    assert p.returncode != 0
