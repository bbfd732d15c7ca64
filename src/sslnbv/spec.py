"""Options declared once: frozen dataclasses whose fields carry their help, range and role.

A spec is a frozen dataclass deriving from :class:`Spec`. Each field's help is the
docstring under it (the habit of every config here, and what CleanRL's ``tyro`` reads);
its checks are given with :func:`option`::

    @dataclass(frozen=True)
    class Protocol(Spec):
        reps: int = option(50, low=1)
        \"\"\"Cycles per fold.\"\"\"

Construction checks every field, whatever the entry point (a CLI flag, ``--set``, a
sweep's TOML, Python): ``Protocol(reps=0)`` raises ``ValueError: Protocol.reps must be at
least 1, got 0``. The command line builds its options from the same fields
(:mod:`sslnbv.spec_cli`), and a run records the fields marked ``record``.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import math
import textwrap
import typing
from collections.abc import Callable, Iterable, Sequence
from dataclasses import MISSING, Field
from typing import Any

RECORD_KINDS = ("key", "summary", "both")
"""``key``: the value fixes a run's records (a rerun that differs starts afresh);
``summary``: it is written with the results; ``both``."""


def option(default: Any = MISSING, *, default_factory: Any = MISSING, low: float | None = None,
           high: float | None = None, choices: Iterable[Any] | Callable[[], Iterable[Any]]
           | None = None, flag: str | None = None, parse: Callable[[str], Any] | None = None,
           record: str | None = None, cli: bool = True, multiple: bool = False,
           argument: bool = False) -> Any:
    """A spec field with its checks.

    Parameters
    ----------
    low, high : float, optional
        Inclusive bounds of a number (of each item of a tuple of numbers). A float must
        also be finite.
    choices : iterable or callable, optional
        The values allowed (a callable is asked at check time: registries grow).
    flag : str, optional
        The command-line name where it is not the field's (``move-cost`` for
        ``move_cost_per_m``).
    parse : callable, optional
        Turns text into the value, for types a flag cannot hold (tuples, dicts): a field
        given text is parsed on construction.
    record : str, optional
        One of :data:`RECORD_KINDS`.
    cli : bool
        Whether the command line offers it.
    multiple : bool
        A tuple of text the command line gathers from the flag given again and again.
    argument : bool
        The command line takes it by position, not as a flag (a tuple: every value left).
    """
    if record is not None and record not in RECORD_KINDS:
        raise ValueError(f"record must be one of {RECORD_KINDS}, got {record!r}")
    meta = {"low": low, "high": high, "choices": choices, "flag": flag, "parse": parse,
            "record": record, "cli": cli, "multiple": multiple, "argument": argument}
    return dataclasses.field(default=default, default_factory=default_factory,
                             metadata=meta)


class Spec:
    """Base of a frozen spec dataclass: its fields are checked on construction."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if isinstance(value, list):  # TOML and JSON give lists
                object.__setattr__(self, f.name, tuple(value))
            elif isinstance(value, str) and f.metadata.get("parse"):  # a command line's text
                try:
                    object.__setattr__(self, f.name, f.metadata["parse"](value))
                except ValueError as err:
                    raise ValueError(f"{type(self).__name__}.{f.name} {err}") from None
        check_fields(self)


def check_fields(spec: Any) -> None:
    """Raise ValueError naming the first field of ``spec`` outside its range or choices."""
    for f in dataclasses.fields(spec):
        value = getattr(spec, f.name)
        if value is None:
            continue
        problem = _problem(f, value)
        if problem:
            raise ValueError(f"{type(spec).__name__}.{f.name} {problem}, got {value!r}")


def _problem(f: Field, value: Any) -> str:
    meta = f.metadata
    choices = meta.get("choices")
    if choices is not None:
        allowed = tuple(choices() if callable(choices) else choices)
        if value not in allowed:
            return "must be one of " + ", ".join(map(str, allowed))
    items = value if isinstance(value, tuple) else (value,)
    for item in items:
        if isinstance(item, bool) or not isinstance(item, int | float):
            continue
        if isinstance(item, float) and not math.isfinite(item):
            return "must be a finite number"
        low, high = meta.get("low"), meta.get("high")
        if low is not None and high is not None and not low <= item <= high:
            return f"must be in [{low}, {high}]"
        if low is not None and item < low:
            return f"must be at least {low}"
        if high is not None and item > high:
            return f"must be at most {high}"
    return ""


def items(text: str) -> tuple[str, ...]:
    """``a, b,c`` -> ``("a", "b", "c")``: a command line's list (``parse=items``)."""
    return tuple(t.strip() for t in text.split(",") if t.strip())


def ints(text: str) -> tuple[int, ...]:
    """``1,3`` -> ``(1, 3)``."""
    try:
        return tuple(int(t) for t in items(text))
    except ValueError:
        raise ValueError(f"expected integers separated by commas, e.g. 1,3; got {text!r}"
                         ) from None


def floats(text: str) -> tuple[float, ...]:
    """``0.02,-0.04,40`` -> ``(0.02, -0.04, 40.0)``."""
    try:
        return tuple(float(t) for t in items(text))
    except ValueError:
        raise ValueError(f"expected numbers separated by commas, e.g. 0.02,-0.04,40; got "
                         f"{text!r}") from None


def organ_weights(text: str) -> dict[str, float]:
    """``fruit=5,flower=2`` -> ``{"fruit": 5.0, "flower": 2.0}``."""
    weights = {}
    for item in items(text):
        organ, _, value = item.partition("=")
        try:
            weights[organ.strip()] = float(value)
        except ValueError:
            raise ValueError(f"organ weights are ORGAN=WEIGHT pairs, e.g. fruit=5,flower=2; "
                             f"got {item!r}") from None
    return weights


@functools.cache
def field_help(cls: type) -> dict[str, str]:
    """The docstring under each field of dataclass ``cls`` (and of its bases), one
    paragraph joined into a line."""
    found: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) \
            else []
        for node, after in zip(body, body[1:], strict=False):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                    and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                    and isinstance(after.value.value, str)):
                first = inspect.cleandoc(after.value.value).split("\n\n")[0]
                found[node.target.id] = " ".join(first.split())
    return found


def recorded(spec: Any, kind: str) -> dict[str, Any]:
    """The fields of ``spec`` marked ``record=kind`` or ``"both"``, as JSON-ready values
    (nested specs merged in, paths as text)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(spec):
        value = getattr(spec, f.name)
        if dataclasses.is_dataclass(value) and isinstance(value, Spec):
            out.update(recorded(value, kind))
        elif f.metadata.get("record") in (kind, "both"):
            out[f.name] = _plain(value)
    return out


def _plain(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if value is None or isinstance(value, bool | int | float | str | dict):
        return value
    return str(value)


def flat_fields(cls: type) -> list[tuple[tuple[str, ...], Field]]:
    """Every field of spec ``cls`` by its path, a nested spec's fields in its place."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        kind = hints[f.name]
        if isinstance(kind, type) and issubclass(kind, Spec):
            out += [((f.name, *path), g) for path, g in flat_fields(kind)]
        else:
            out.append(((f.name,), f))
    return out


def build_specs(classes: Sequence[type], values: dict[str, Any]) -> tuple[Any, ...]:
    """One instance of each spec of ``classes`` from flat keyword ``values``: each key is
    a field of one of them, a nested spec's fields named alone (``workers``, not
    ``execution.workers``). Raises ValueError on a key no class has."""
    nested: list[dict[str, Any]] = [{} for _ in classes]
    left = dict(values)
    for target, cls in zip(nested, classes, strict=True):
        for f in dataclasses.fields(cls):  # a field given whole, a nested spec too
            if f.name in left:
                target[f.name] = left.pop(f.name)
        for path, f in flat_fields(cls):
            if len(path) > 1 and f.name in left:
                node = target
                for part in path[:-1]:
                    if not isinstance(node.setdefault(part, {}), dict):
                        raise ValueError(f"{part} is given whole and {f.name} beside it: "
                                         f"give one")
                    node = node[part]
                node[f.name] = left.pop(f.name)
    if left:
        names = sorted(f.name for cls in classes for _, f in flat_fields(cls))
        raise ValueError(f"unknown option(s) {', '.join(sorted(left))}; valid: "
                         f"{', '.join(names)}")
    return tuple(_build(cls, v) for cls, v in zip(classes, nested, strict=True))


def _build(cls: type, values: dict[str, Any]) -> Any:
    hints = typing.get_type_hints(cls)
    return cls(**{k: _build(hints[k], v) if isinstance(v, dict) and isinstance(hints[k], type)
                  and issubclass(hints[k], Spec) else v for k, v in values.items()})
