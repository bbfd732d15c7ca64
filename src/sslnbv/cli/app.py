"""The ``sslnbv`` Typer app and what every command shares: one-line errors, ``--json``.

Every error a user can cause (bad arguments, files, OS errors) ends in one line naming what
was wrong and exit code 2; anything else in one line and exit code 1. Either way the
traceback goes to :func:`sslnbv.files.error_log_path`, and ``--debug`` shows it.
"""

from __future__ import annotations

import functools
import json
import re
import sys
import traceback
from collections.abc import Callable
from typing import Any

import typer
import typer.core

from sslnbv.files import describe_error, log_traceback
from sslnbv.progress import console
from sslnbv.spec_cli import with_specs

try:  # Typer vendors Click in its recent releases; older ones use Click itself
    from typer._click import exceptions as click_errors
except ImportError:  # pragma: no cover - depends on the Typer release
    from click import exceptions as click_errors  # type: ignore[no-redef]


class OneLineErrors(typer.core.TyperGroup):
    """A bad flag or value ends in one line and exit code 2, like every user error here."""

    def main(self, *args: Any, **kwargs: Any) -> Any:
        try:
            code = super().main(*args, **{**kwargs, "standalone_mode": False})
        except click_errors.NoArgsIsHelpError as err:
            err.show()
            sys.exit(err.exit_code)
        except click_errors.ClickException as err:
            typer.echo(f"error: {err.format_message()}", err=True)
            sys.exit(err.exit_code)
        except typer.Abort:
            sys.exit(1)
        sys.exit(code if isinstance(code, int) else 0)  # typer.Exit(code) returns its code


app = typer.Typer(add_completion=False, no_args_is_help=True, cls=OneLineErrors,
                  help="SSL-NBV: self-supervised next-best-view planning for 3D plant "
                       "reconstruction.")

USER_ERRORS = (ValueError, KeyError, OSError)
_OPTIONS = {"debug": False}

@app.callback()
def _global_options(
    debug: bool = typer.Option(False, "--debug", help="Show the traceback of an error."),
) -> None:
    _OPTIONS["debug"] = debug


def _fail(err: BaseException, code: int) -> typer.Exit:
    log = log_traceback(' '.join(sys.argv))
    if _OPTIONS["debug"]:
        traceback.print_exc()
    line = describe_error(err)
    if code != 2:
        line = (f"internal error {type(err).__name__}: {line} (traceback in "
                f"{log or 'no log: it is unwritable'}; --debug shows it)")
    typer.echo(f"error: {line}", err=True)
    return typer.Exit(code)


def _in_flag_terms(err: BaseException, flags: dict[str, str]) -> BaseException:
    """A library error in the flags the user typed: a parameter of the command that opens
    it (``views 33 out of range`` -> ``--views 33 ...``), or one with an underscore or its
    spec's name anywhere (``allow_seen_plants``, ``EvalConfig.reps`` -> ``--reps``)."""
    text = original = describe_error(err)
    for name, flag in flags.items():
        if text.startswith(f"{name} "):
            text = f"{flag} {text[len(name) + 1:]}"
        if "_" in name or "." in name:
            text = re.sub(rf"(?<![\w.-]){re.escape(name)}(?!\w)", flag, text)
    return err if text == original else ValueError(text)


def command(fn: Callable[..., Any] | None = None, /, hide: tuple[str, ...] = (),
            defaults: dict[str, Any] | None = None, **specs: type) -> Any:
    """Register ``fn`` as a command (``@command``), or one taking the fields of ``specs``
    as options (``@command(world=WorldSpec)``: :func:`~sslnbv.spec_cli.with_specs`);
    errors end in one clear line (see the module doc)."""
    if fn is None:
        return functools.partial(command, hide=hide, defaults=defaults, **specs)
    options = with_specs(hide, defaults, **specs)(fn)
    flags = options.flags  # type: ignore[attr-defined]

    @functools.wraps(options)
    def run(*args: Any, **kwargs: Any) -> Any:
        try:
            return options(*args, **kwargs)
        except (typer.Exit, typer.Abort, KeyboardInterrupt):
            raise
        except USER_ERRORS as err:
            raise _fail(_in_flag_terms(err, flags), 2) from None
        except Exception as err:  # noqa: BLE001 - a bug: one line here, traceback logged
            raise _fail(err, 1) from None

    return app.command(fn.__name__.rstrip("_").replace("_", "-"))(run)


def emit_json(obj: Any) -> None:
    """The one JSON object of ``--json`` on stdout."""
    sys.stdout.write(json.dumps(obj) + "\n")


def output(obj: Any, json_out: bool, *lines: Any) -> None:
    """``obj`` as the JSON object of ``--json``, else ``lines`` for a reader."""
    if json_out:
        return emit_json(obj)
    for line in lines:
        console.print(line)
