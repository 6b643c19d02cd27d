"""Man pages generated from the CLI itself (the same help records ``--help`` prints).

``python -m oprl_cli.cli.manpage man/`` rewrites ``man/oprl.1`` and ``man/oprl-<cmd>.1``;
``--check`` exits 1 when any page is stale (``tests/test_docs_drift.py`` runs the check).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import typer.main
from typer._click import Context

from oprl_cli import __version__

MAN_DIR = Path(__file__).resolve().parents[2] / "man"
DATE = "2026"  # fixed, so pages are reproducible


def _esc(text: str) -> str:
    out = text.replace("\\", "\\e").replace("-", "\\-")
    lines = []
    for ln in out.splitlines():
        if ln.startswith((".", "'")):
            ln = "\\&" + ln
        lines.append(ln)
    return "\n".join(lines)


def _paragraphs(text: str) -> list[str]:
    paras, cur = [], []
    for ln in (text or "").splitlines():
        if ln.strip():
            cur.append(ln.strip())
        elif cur:
            paras.append(" ".join(cur))
            cur = []
    if cur:
        paras.append(" ".join(cur))
    return paras


def _summary(para: str) -> str:
    """First clause of a help paragraph: up to the first ':' or sentence end."""
    cut = len(para)
    for sep in (": ", ". ", "; "):
        i = para.find(sep)
        if 0 < i < cut:
            cut = i
    return para[:cut].rstrip(".:")


def _root_group():
    from oprl_cli.cli import app

    return typer.main.get_command(app)


def _params_section(cmd, ctx) -> list[str]:
    out = []
    cmd.get_params(ctx)  # a command may fill its help texts in then (AlgorithmHelpCommand)
    args = [p for p in cmd.params if p.param_type_name == "argument"]
    opts = [p for p in cmd.params if p.param_type_name == "option" and not p.hidden]
    if args:
        out.append(".SH ARGUMENTS")
        for p in args:
            rec = p.get_help_record(ctx) if hasattr(p, "get_help_record") else None
            name = (p.metavar or p.name or "").upper()
            out += [".TP", f".B {_esc(name)}", _esc(rec[1] if rec else (p.help or ""))]
    if opts:
        out.append(".SH OPTIONS")
        for p in opts:
            rec = p.get_help_record(ctx)
            if rec is None:
                continue
            out += [".TP", f".B {_esc(rec[0])}", _esc(rec[1] or "")]
    return out


def _examples_section(name: str) -> list[str]:
    """EXAMPLES from :mod:`oprl_cli.cli.examples` (the same ones ``--help`` shows)."""
    from oprl_cli.cli.examples import EXAMPLES

    ex = EXAMPLES.get(name)
    if not ex:
        return []
    out = [".SH EXAMPLES"]
    for what, line in ex:
        out += [".PP", _esc(what.rstrip(".") + ":"), ".RS 4", ".nf", _esc(line), ".fi", ".RE"]
    return out


def render_command(name: str, cmd, parent_ctx) -> str:
    ctx = Context(cmd, info_name=name.split()[-1], parent=parent_ctx)
    usage = " ".join(cmd.collect_usage_pieces(ctx))
    paras = _paragraphs(cmd.help or "")
    summary = _summary(paras[0] if paras else name)
    slug = name.replace(" ", "-")  # a subcommand: `labels import` -> oprl-labels-import(1)
    page = [
        f'.TH "OPRL-{slug.upper()}" "1" "{DATE}" "oprl {__version__}" "oprl manual"',
        ".SH NAME",
        f"oprl\\-{_esc(slug)} \\- {_esc(summary.rstrip('.'))}",
        ".SH SYNOPSIS",
        f".B oprl {_esc(name)}",
        _esc(usage),
        ".SH DESCRIPTION",
    ]
    for para in paras:
        page += [_esc(para), ".PP"]
    if page[-1] == ".PP":
        page.pop()
    page += _params_section(cmd, ctx)
    subs = getattr(cmd, "commands", None) or {}
    if subs:  # a command group (`oprl labels`): its subcommands have their own pages
        page.append(".SH COMMANDS")
        for sub in sorted(subs):
            sp = _paragraphs(subs[sub].help or "")
            page += [".TP", f".BR oprl\\-{_esc(slug)}\\-{_esc(sub)} (1)",
                     _esc(_summary(sp[0] if sp else ""))]
    page += _examples_section(name)
    page += [".SH EXIT STATUS", "0 on success; 2 on bad input or usage (one line on stderr); "
             "1 on an internal error; 130 when interrupted.",
             ".SH SEE ALSO", ".BR oprl (1)"]
    return "\n".join(page) + "\n"


def render_root(group) -> str:
    ctx = Context(group, info_name="oprl")
    page = [
        f'.TH "OPRL" "1" "{DATE}" "oprl {__version__}" "oprl manual"',
        ".SH NAME",
        "oprl \\- offline preference\\-based reward learning",
        ".SH SYNOPSIS",
        ".B oprl",
        "[\\-\\-verbose] COMMAND [ARGS]...",
        ".SH DESCRIPTION",
    ]
    for para in _paragraphs(group.help or ""):
        page += [_esc(para), ".PP"]
    page += [_esc("Each command reads and writes self-describing HDF5 or Minari files. It prints "
                  "the path of what it wrote on stdout; when its input argument is omitted or "
                  "'-' it reads the input path from stdin, so the stages compose as a pipeline. "
                  "Progress, tables and logs go to stderr.")]
    page += _params_section(group, ctx)
    page.append(".SH COMMANDS")
    for name in sorted(group.commands):
        cmd = group.commands[name]
        paras = _paragraphs(cmd.help or "")
        page += [".TP", f".BR oprl\\-{_esc(name)} (1)", _esc(_summary(paras[0] if paras else ""))]
    page += [".SH EXIT STATUS", "0 on success; 2 on bad input or usage (one line on stderr "
             "naming the file, the problem and the fix); 1 on an internal error; 130 when "
             "interrupted.",
             ".SH ENVIRONMENT",
             ".TP", ".B MINARI_DATASETS_PATH", "Root of local Minari datasets (default "
             "~/.minari/datasets).",
             ".TP", ".B MUJOCO_GL", "OpenGL platform for offscreen MuJoCo rendering (egl or "
             "osmesa).",
             ".SH SEE ALSO",
             ", ".join(f"oprl\\-{_esc(n)}(1)" for n in sorted(group.commands))]
    return "\n".join(page) + "\n"


def render_all() -> dict[str, str]:
    group = _root_group()
    root_ctx = Context(group, info_name="oprl")
    pages = {"oprl.1": render_root(group)}
    for name, cmd in sorted(group.commands.items()):
        pages[f"oprl-{name}.1"] = render_command(name, cmd, root_ctx)
        sub_ctx = Context(cmd, info_name=name, parent=root_ctx)
        for sub, sub_cmd in sorted((getattr(cmd, "commands", None) or {}).items()):
            pages[f"oprl-{name}-{sub}.1"] = render_command(f"{name} {sub}", sub_cmd, sub_ctx)
    return pages


def check(man_dir: Path = MAN_DIR) -> list[str]:
    problems = []
    pages = render_all()
    for fname, text in pages.items():
        p = man_dir / fname
        if not p.exists():
            problems.append(f"{p}: missing")
        elif p.read_text() != text:
            problems.append(f"{p}: stale")
    for p in sorted(man_dir.glob("*.1")):
        if p.name not in pages:
            problems.append(f"{p}: no such command any more")
    return problems


def write(man_dir: Path = MAN_DIR) -> None:
    man_dir.mkdir(parents=True, exist_ok=True)
    pages = render_all()
    for p in man_dir.glob("*.1"):
        if p.name not in pages:
            p.unlink()
    for fname, text in pages.items():
        (man_dir / fname).write_text(text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("dir", nargs="?", default=str(MAN_DIR))
    ap.add_argument("--check", action="store_true")
    a = ap.parse_args()
    if not a.check:
        write(Path(a.dir))
    probs = check(Path(a.dir))
    for p in probs:
        print(p, file=sys.stderr)
    sys.exit(1 if probs else 0)


if __name__ == "__main__":
    main()
