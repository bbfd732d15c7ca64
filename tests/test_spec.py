"""Specs: fields checked on construction, help read from the docstrings under them."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from sslnbv.spec import Spec, field_help, option, recorded


@dataclass(frozen=True)
class Demo(Spec):
    reps: int = option(50, low=1, record="key")
    """Cycles per fold.

    A second paragraph the help leaves out."""
    share: float = option(0.5, low=0, high=1, record="summary")
    """A share of
    something."""
    mode: str = option("a", choices=("a", "b"))
    """One of two."""
    sizes: tuple[int, ...] = option((1, 2), low=1)
    """Each at least one."""


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"reps": 0}, "Demo.reps must be at least 1, got 0"),
    ({"share": 1.5}, "Demo.share must be in [0, 1], got 1.5"),
    ({"share": float("nan")}, "Demo.share must be a finite number, got nan"),
    ({"mode": "c"}, "Demo.mode must be one of a, b, got 'c'"),
    ({"sizes": (3, 0)}, "Demo.sizes must be at least 1, got (3, 0)"),
])
def test_a_bad_value_is_refused_naming_field_and_value(kwargs, message) -> None:
    with pytest.raises(ValueError) as err:
        Demo(**kwargs)
    assert str(err.value) == message


def test_help_is_the_first_paragraph_of_the_docstring_under_the_field() -> None:
    assert field_help(Demo) == {"reps": "Cycles per fold.", "share": "A share of something.",
                                "mode": "One of two.", "sizes": "Each at least one."}


def test_recorded_fields_by_kind() -> None:
    spec = Demo(reps=3)
    assert recorded(spec, "key") == {"reps": 3}
    assert recorded(spec, "summary") == {"share": 0.5}
