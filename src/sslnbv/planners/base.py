"""The planner interface and its registry.

A planner sees one reconstruction cycle: ``reset`` once at the start, then ``select``
before every move. Planners are registered by name, so the evaluator never branches on
names::

    @register_planner("my-planner")
    class MyPlanner(Planner):
        def select(self, state): ...

Each layer registers its own: the modules of :mod:`sslnbv.planners` when the package is
imported, the learned planners of :mod:`sslnbv.learning` (and any other package's) through
the entry-point group :data:`ENTRY_POINT_GROUP`, whose names are listed without importing
them and loaded on first use::

    # another package's pyproject.toml
    [project.entry-points."sslnbv.planners"]
    my-planner = "my_package.planner:MyPlanner"
"""

from __future__ import annotations

from collections.abc import Callable
from importlib.metadata import EntryPoint, entry_points
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from sslnbv.env.cycle import CycleState, ReconstructionCycle

ENTRY_POINT_GROUP = "sslnbv.planners"
"""Entry points ``name = "module:Factory"``: a planner ``name`` built by ``Factory(**kwargs)``."""


class Planner:
    """Base class: chooses the next view of a cycle from what was observed so far."""

    name: str = "planner"

    def reset(self, cycle: ReconstructionCycle, rng: np.random.Generator) -> None:
        """Start a new cycle. ``cycle`` gives the candidates, the camera and, for the
        oracles only, the ground truth; ``rng`` is the planner's own generator."""
        self.cycle = cycle
        self.rng = rng

    def start_view(self, view: int) -> int:
        """The view a cycle starts from, given the episode's random ``view``: that view
        for every planner whose protocol does not fix its own (called after ``reset``)."""
        return view

    def select(self, state: CycleState) -> int:
        """Index of the next view; must be an unvisited candidate."""
        raise NotImplementedError


PlannerFactory = Callable[..., Planner]
_REGISTRY: dict[str, PlannerFactory] = {}


def register_planner(name: str) -> Callable[[PlannerFactory], PlannerFactory]:
    """Class decorator: make a planner available by ``name`` (CLI ``--planner NAME``)."""

    def wrap(factory: PlannerFactory) -> PlannerFactory:
        _REGISTRY[name] = factory
        return factory

    return wrap


def _entry_points() -> dict[str, EntryPoint]:
    """The planners other layers and packages declare, by name, not imported yet."""
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def planner_names() -> list[str]:
    """Every planner name: registered here, or declared by an entry point."""
    return sorted(set(_REGISTRY) | set(_entry_points()))


def planner_factory(name: str) -> PlannerFactory:
    """What builds planner ``name`` (an entry point is loaded and registered on first use).

    Raises
    ------
    ValueError
        If no planner has that name.
    """
    if name not in _REGISTRY:
        declared = _entry_points()
        if name not in declared:
            raise ValueError(f"unknown planner {name!r}; choose one of "
                             f"{', '.join(planner_names())}")
        register_planner(name)(declared[name].load())
    return _REGISTRY[name]


def check_planner(name: str) -> None:
    """Fail clearly, before any work, on a planner name that is not registered."""
    planner_factory(name)


def make_planner(name: str, **kwargs: Any) -> Planner:
    """Build a registered planner; ``kwargs`` go to its constructor (e.g. ``checkpoint``)."""
    planner = planner_factory(name)(**kwargs)
    planner.name = name
    return planner


def unvisited(state: CycleState) -> np.ndarray:
    """Indices of the candidates not visited yet."""
    return np.flatnonzero(~state.visited)
