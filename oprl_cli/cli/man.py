"""`oprl man [COMMAND]`: the manual pages, from any install (editable ones included)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from typing import Annotated, Optional

import typer

from oprl_cli.cli.app import app


@app.command("man")
def man(
    command: Annotated[Optional[str], typer.Argument(
        help="The command whose page to show (omit for the oprl page).", show_default=False)]
    = None,
    roff: Annotated[bool, typer.Option("--roff", help="Print the page's roff source (what "
                                       "man/ holds) instead of formatting it.")] = False,
) -> None:
    """Show a command's manual page: the same page as `man oprl-COMMAND`, generated from the
    CLI itself, so it is always current and needs no MANPATH. On a terminal it opens in man's
    pager; otherwise the formatted text goes to stdout.
    """
    from oprl_cli.cli.manpage import render_all
    from oprl_cli.errors import OprlError

    pages = render_all()
    fname = f"oprl-{command}.1" if command and command != "oprl" else "oprl.1"
    if fname not in pages:
        known = sorted(p[5:-2] for p in pages if p.startswith("oprl-"))
        raise OprlError(f"no manual page for '{command}'; commands: {', '.join(known)}")
    text = pages[fname]
    if roff:
        sys.stdout.write(text)
        return
    man_bin = shutil.which("man")
    if man_bin and sys.stdout.isatty():
        subprocess.run([man_bin, "-l", "-"], input=text, text=True, check=False)
        return
    if man_bin:
        env = dict(os.environ, MANPAGER="cat", PAGER="cat", MANWIDTH="80", MAN_KEEP_FORMATTING="")
        p = subprocess.run([man_bin, "-l", "-"], input=text, text=True, capture_output=True,
                           env=env, check=False)
        if p.returncode == 0 and p.stdout.strip():
            sys.stdout.write(_plain(p.stdout))
            return
    sys.stdout.write(plain_text(text))


def _plain(s: str) -> str:
    """Drop overstrike bold/underline (``x\\bx``, ``_\\bx``) that some man setups emit."""
    import re

    return re.sub(r".\x08", "", s)


def plain_text(roff: str) -> str:
    """A readable text rendering of oprl's (simple) pages where no man is installed."""
    out = []
    for ln in roff.splitlines():
        if ln.startswith(".TH"):
            continue
        if ln.startswith(".SH "):
            out += ["", ln[4:].strip('"')]
        elif ln.startswith((".B ", ".BR ")):
            out.append("  " + ln.split(" ", 1)[1])
        elif ln.startswith("."):
            if ln in (".PP", ".TP"):
                out.append("")
        else:
            out.append("    " + ln)
    text = "\n".join(out).replace("\\-", "-").replace("\\e", "\\").replace("\\&", "")
    return text.lstrip("\n") + "\n"
