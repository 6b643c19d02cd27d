"""Command-line interface: thin glue over oprl's Python API.

``main`` runs the typer app with csvkit-style behaviour: SIGPIPE ends quietly, bad input is one
line on stderr with exit code 2 (a traceback only with ``--verbose``).

Lazy imports here are for start-up time: ``oprl --help`` (and every command) imports every
command module, so a command imports the API (and through it the domain: torch, gymnasium,
MuJoCo) inside its function, when it runs.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import signal
import sys
import traceback

import typer
from typer._click.exceptions import ClickException, NoArgsIsHelpError  # typer 0.29 vendors click

from oprl_cli.cli.app import app
from oprl_cli.cli.common import STATE
from oprl_cli.errors import OprlError

# Every command module; each registers its commands on ``app`` when imported.
COMMAND_MODULES = [
    "oprl_cli.cli.info",
    "oprl_cli.cli.collect",
    "oprl_cli.cli.pool",
    "oprl_cli.cli.query",
    "oprl_cli.cli.label",
    "oprl_cli.cli.fit_reward",
    "oprl_cli.cli.learn_reward",
    "oprl_cli.cli.relabel",
    "oprl_cli.cli.train_policy",
    "oprl_cli.cli.eval",
    "oprl_cli.cli.degradation",
    "oprl_cli.cli.table",
    "oprl_cli.cli.render",
    "oprl_cli.cli.reward_map",
    "oprl_cli.cli.man",
    "oprl_cli.cli.labels",
    "oprl_cli.cli.export",
]

for _m in COMMAND_MODULES:
    if importlib.util.find_spec(_m) is not None:
        importlib.import_module(_m)

from oprl_cli.cli.examples import attach as _attach_examples  # noqa: E402

_attach_examples(app)  # each command's EXAMPLES: its --help epilog and its man page's section


#: Every option of every command can also be given as an environment variable
#: ``OPRL_<COMMAND>_<OPTION>`` (upper case, dashes as underscores: ``OPRL_COLLECT_STEPS=3000``,
#: ``OPRL_TRAIN_POLICY_ITERATIONS=5``); an option on the command line wins. The README's docs
#: test (tests/test_readme.py) runs the README's pipeline as written at small sizes this way.
ENVVAR_PREFIX = "OPRL"


def _command():
    """The click command typer builds from ``app``, with the environment variables left out of
    each option's help (the rule above is documented once, in the README; the help and the man
    pages stay the same)."""
    cmd = typer.main.get_command(app)

    def hide(c) -> None:
        for prm in c.params:
            prm.show_envvar = False
        for sub in getattr(c, "commands", {}).values():
            hide(sub)

    hide(cmd)
    return cmd


def _command_path(e: ClickException) -> str:
    ctx = getattr(e, "ctx", None)
    return ctx.command_path if ctx is not None and ctx.command_path else "oprl"


def usage_message(e: ClickException) -> str:
    """typer's (click's) own error as oprl's one line: what is wrong in which command, and
    where the options are documented (``oprl: error: eval: No such option: --bogus; see
    `oprl eval --help```)."""
    where = _command_path(e)
    sub = where[len("oprl"):].strip() if where.startswith("oprl") else where
    msg = " ".join(e.format_message().split())
    return f"{sub + ': ' if sub else ''}{msg.rstrip('.')}; see `{where} --help`"


def _fail(msg: str, code: int) -> None:
    sys.stderr.write(f"oprl: error: {msg}\n")
    sys.stderr.flush()
    raise SystemExit(code)


def main(argv: list[str] | None = None) -> None:
    if hasattr(signal, "SIGPIPE"):
        signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    from oprl_cli import runtime

    runtime.configure()  # the process settings, once, before torch or MuJoCo is imported
    args = list(sys.argv[1:] if argv is None else argv)
    STATE.verbose = "--verbose" in args or os.environ.get("OPRL_VERBOSE") == "1"
    if "--verbose" in args and args.index("--verbose") > 0:
        args = [a for a in args if a != "--verbose"]
    from oprl_cli.formats.common import set_command

    set_command(list(sys.argv[1:] if argv is None else argv))
    try:
        rc = _command().main(args=args, prog_name="oprl", standalone_mode=False,
                             auto_envvar_prefix=ENVVAR_PREFIX)
    except OprlError as e:
        if STATE.verbose:
            traceback.print_exc()
        _fail(str(e).replace("\n", " "), e.exit_code)
    except typer.Exit as e:
        _interrupted(e.exit_code)
        raise SystemExit(e.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        sys.stderr.write("oprl: interrupted\n")
        raise SystemExit(130)
    except NoArgsIsHelpError as e:  # `oprl` or `oprl labels` alone: the help, then one line
        sys.stderr.write(e.format_message().rstrip() + "\n")
        where = _command_path(e)
        _fail(f"no command given; choose one of the commands above (`{where} COMMAND --help`)", 2)
    except ClickException as e:  # typer's own: unknown option, missing argument, bad value
        if STATE.verbose:
            traceback.print_exc()
        _fail(usage_message(e), 2)
    except BrokenPipeError:
        try:
            sys.stdout = None  # type: ignore[assignment]
        finally:
            os._exit(141)
    except Exception as e:  # noqa: BLE001 - last resort: one line unless --verbose
        if STATE.verbose:
            traceback.print_exc()
        _fail(f"internal error: {type(e).__name__}: {e} (run with --verbose for a traceback)", 1)
    if isinstance(rc, int) and rc:
        _interrupted(rc)
        raise SystemExit(rc)


def _interrupted(code: int) -> None:
    """typer turns Ctrl-C (KeyboardInterrupt) into a silent exit code 130: say so."""
    if code == 130:
        sys.stderr.write("oprl: interrupted\n")
        sys.stderr.flush()
