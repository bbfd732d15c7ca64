"""The ``sslnbv`` command line (docs: the CLI reference). Each command is a thin layer over
the library: :mod:`~sslnbv.cli.app` holds the app and its error handling, the command
modules register on it."""

from __future__ import annotations

from sslnbv.cli.app import Report, app, command

__all__ = ["Report", "app", "command", "main"]


def main() -> None:
    from sslnbv.cli import commands, ros  # noqa: F401 - registers the commands

    app()
