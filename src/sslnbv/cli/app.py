"""The ``sslnbv`` Typer app and what every command shares: options from specs, what it
reports, one-line errors.

A command returns its :class:`Report`, printed for a reader or, with ``--json``, as one
JSON object on stdout. Every error a user can cause (bad arguments, files, OS errors) ends
in one line naming what was wrong and exit code 2; anything else in one line and exit code
1. Either way the traceback goes to :func:`sslnbv.files.error_log_path`, and ``--debug``
shows it.
"""

from __future__ import annotations

import functools
import inspect
import re
import sys
import traceback
from collections.abc import Callable
from json import dumps
from typing import Any

import typer
import typer.core

from sslnbv.files import describe_error, log_traceback
from sslnbv.progress import console
from sslnbv.spec import build_specs
from sslnbv.spec_cli import flag_names, own_parameters, spec_parameters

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
JSON = inspect.Parameter("json_out", inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation=bool,
                         default=typer.Option(False, "--json",
                                              help="Print one JSON object on stdout."))


@app.callback()
def _global_options(
    debug: bool = typer.Option(False, "--debug", help="Show the traceback of an error."),
) -> None:
    _OPTIONS["debug"] = debug


class Report:
    """What a command reports: ``lines`` (text or Rich renderables) for a reader; with
    ``--json``, its ``result`` alone as one JSON object on stdout."""

    def __init__(self, result: Any, *lines: Any) -> None:
        self.result, self.lines = result, lines

    def show(self, as_json: bool) -> None:
        if as_json:
            sys.stdout.write(dumps(self.result) + "\n")
            return
        for line in self.lines:
            console.print(line)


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


def command(fn: Callable[..., Report] | None = None, /, *, json: bool = False,
            hide: tuple[str, ...] = (), defaults: dict[str, Any] | None = None,
            **specs: type) -> Any:
    """Register ``fn``, which returns its :class:`Report`, as a command (``@command``);
    with ``json`` it takes ``--json``. Its parameters named in ``specs`` are those specs
    (``@command(world=WorldSpec)``): the command line offers their fields instead (but
    those in ``hide``; ``defaults``: this command's own defaults of some), and ``fn`` is
    given them built. Errors end in one clear line (see the module doc)."""
    if fn is None:
        return functools.partial(command, json=json, hide=hide, defaults=defaults, **specs)
    own = ([JSON] if json else []) + own_parameters(fn, specs)
    fields = {name: spec_parameters(cls, hide, defaults) for name, cls in specs.items()}
    params = own + [p for ps in fields.values() for p in ps]
    if len(params) != len({p.name for p in params}):
        raise TypeError(f"{fn.__name__}: two options share a name in {params}")
    flags = flag_names(own, specs, {p.name for p in params})

    def run(json_out: bool = False, **kwargs: Any) -> None:
        try:  # a flag's text is parsed by its field (option(parse=...))
            built = {name: build_specs((cls,), {p.name: kwargs.pop(p.name)
                                                for p in fields[name]})[0]
                     for name, cls in specs.items()}
            fn(**kwargs, **built).show(json_out)
        except (typer.Exit, typer.Abort, KeyboardInterrupt):
            raise
        except USER_ERRORS as err:
            raise _fail(_in_flag_terms(err, flags), 2) from None
        except Exception as err:  # noqa: BLE001 - a bug: one line here, traceback logged
            raise _fail(err, 1) from None

    run.__doc__ = fn.__doc__
    run.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
    return app.command(fn.__name__.rstrip("_").replace("_", "-"))(run)
