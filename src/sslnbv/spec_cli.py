"""Command-line parameters made from spec fields (:mod:`sslnbv.spec`), never retyped: the
generic layer between specs and a Typer app, what ``tyro`` is for dataclasses.

:func:`spec_parameters` gives one parameter per field of a spec (a nested spec's fields in
its place), with the field's docstring as help, its default, and ``flag`` or its name as
the flag; :func:`~sslnbv.spec.build_specs` builds the specs back from the values given. A
field is checked where it is declared, so a bad value ends in the field's own message.
Nothing here knows a command: ``sslnbv.cli`` registers its commands with them.
"""

from __future__ import annotations

import inspect
import re
import types
import typing
from collections.abc import Callable
from dataclasses import MISSING
from pathlib import Path
from typing import Any

import typer

from sslnbv.spec import field_help, flat_fields

FLAG_TYPES = (str, int, float, bool, Path)


def _flag_type(hint: Any, meta: typing.Mapping[str, Any]) -> Any:
    """The type a flag holds for a field of type ``hint``: text where the field parses
    it, else the one plain type of the hint (str where the hint admits text)."""
    if meta.get("multiple"):
        return list[str]
    union = typing.get_origin(hint) in (typing.Union, types.UnionType)
    args = [a for a in typing.get_args(hint) if a is not type(None)] if union else [hint]
    if meta.get("argument") and typing.get_origin(args[0]) is tuple:  # every value left
        return types.GenericAlias(list, typing.get_args(args[0])[:1])
    base = str if meta.get("parse") or str in args else args[0]
    if base not in FLAG_TYPES:
        raise TypeError(f"a {hint} field needs option(parse=...) to be a flag")
    return base | None if union else base


def _flag(f: Any) -> str:
    """The flag of field ``f``: its ``flag``, else its name with dashes."""
    return "--" + (f.metadata.get("flag") or f.name.replace("_", "-"))


def spec_parameters(cls: type, hide: tuple[str, ...] = (), defaults: dict[str, Any] | None = None
                    ) -> list[inspect.Parameter]:
    """Keyword parameters for the fields of spec ``cls`` that the command line offers
    (``hide``: left out; ``defaults``: a command's own defaults of some)."""
    params = []
    for path, f in flat_fields(cls):
        if not f.metadata.get("cli", True) or f.name in hide:
            continue
        owner = _owner(cls, path)
        required = f.default is MISSING and f.default_factory is MISSING
        default: Any = (defaults or {}).get(f.name, ... if required else f.default)
        if f.metadata.get("multiple"):
            default = list(default)
        elif f.metadata.get("parse") and isinstance(default, tuple):  # as the user types it
            default = ",".join(map(str, default))
        kind = _flag_type(typing.get_type_hints(owner)[f.name], f.metadata)
        names = _flag(f) + (f"/--no-{_flag(f)[2:]}" if kind is bool else "")
        given = (typer.Argument(default, help=_help(owner, f)) if f.metadata.get("argument")
                 else typer.Option(default, names, help=_help(owner, f)))
        params.append(inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=given,
                                        annotation=kind))
    return params


def _help(owner: type, f: Any) -> str:
    """A field's help without Sphinx roles (``:func:`~a.b``` reads ``b``), and its
    choices."""
    text = re.sub(r":\w+:`~?(?:[\w.]*\.)?([^`]+)`", r"\1", field_help(owner).get(f.name, ""))
    choices = f.metadata.get("choices")
    if choices is not None:
        text += " One of: " + ", ".join(map(str, choices() if callable(choices) else choices))
    return text


def flag_names(own: list[inspect.Parameter], specs: dict[str, type], offered: set[str]
               ) -> dict[str, str]:
    """The flag of each parameter offered (``own`` ones and the fields of ``specs`` among
    ``offered``), by its name and, for a field, by its owner's name too
    (``EvalConfig.reps``: ``--reps``; ``PlannerSpec.name`` and ``name``: ``--planner``)."""
    flags = {p.name: "--" + p.name.replace("_", "-") for p in own}
    for cls in specs.values():
        for path, f in flat_fields(cls):
            if f.name in offered:
                flags[f.name] = flags[f"{_owner(cls, path).__name__}.{f.name}"] = _flag(f)
    return flags


def own_parameters(fn: Callable, specs: dict[str, type]) -> list[inspect.Parameter]:
    """The parameters of ``fn`` but those named in ``specs``, their type hints resolved."""
    hints = typing.get_type_hints(fn)
    return [p.replace(annotation=hints.get(p.name, p.annotation))
            for p in inspect.signature(fn).parameters.values() if p.name not in specs]


def _owner(cls: type, path: tuple[str, ...]) -> type:
    for part in path[:-1]:
        cls = typing.get_type_hints(cls)[part]
    return cls
