"""The ``sslnbv`` command line (README, "Commands"). Each command is a thin layer over the
library."""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable
from typing import Any

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="SSL-NBV: self-supervised next-best-view planning for 3D plant "
                       "reconstruction.")

USER_ERRORS = (ValueError, FileNotFoundError, KeyError, NotADirectoryError)


def command(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Register ``fn`` as a command; bad input ends in one clear line and exit code 2."""

    @functools.wraps(fn)
    def run(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except USER_ERRORS as err:
            msg = err.args[0] if isinstance(err, KeyError) and err.args else err
            typer.echo(f"error: {msg}", err=True)
            raise typer.Exit(2) from None

    return app.command(fn.__name__.rstrip("_").replace("_", "-"))(run)


def emit_json(obj: Any) -> None:
    """The one JSON object of ``--json`` on stdout."""
    sys.stdout.write(json.dumps(obj) + "\n")


def main() -> None:
    from sslnbv.cli import commands  # noqa: F401 - registers the commands

    app()
