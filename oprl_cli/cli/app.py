"""The typer application object; command modules register themselves on it."""

from __future__ import annotations

import typer

from oprl_cli import __version__

app = typer.Typer(
    name="oprl",
    help="Offline preference-based reward learning: pool snippets of an offline dataset, ask "
    "which of two is better, learn a reward, relabel, train a policy offline, evaluate it.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"oprl {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
    verbose: bool = typer.Option(False, "--verbose", help="Show full tracebacks on errors "
                                 "(also accepted after the subcommand)."),
) -> None:
    """Offline preference-based reward learning."""
