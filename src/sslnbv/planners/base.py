"""The planner interface and its registry.

A planner sees one reconstruction cycle: ``reset`` once at the start, then ``select``
before every move. Planners are registered by name, so the evaluator never branches on
names::

    @register_planner("my-planner")
    class MyPlanner(Planner):
        def select(self, state): ...
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from sslnbv.env.cycle import CycleState, ReconstructionCycle


class Planner:
    """Base class: chooses the next view of a cycle from what was observed so far."""

    name: str = "planner"

    def reset(self, cycle: ReconstructionCycle, rng: np.random.Generator) -> None:
        """Start a new cycle. ``cycle`` gives the candidates, the camera and, for the
        oracles only, the ground truth; ``rng`` is the planner's own generator."""
        self.cycle = cycle
        self.rng = rng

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


def planner_names() -> list[str]:
    _load_builtin()
    return sorted(_REGISTRY)


def make_planner(name: str, **kwargs: Any) -> Planner:
    """Build a registered planner; ``kwargs`` go to its constructor (e.g. ``checkpoint``)."""
    _load_builtin()
    if name not in _REGISTRY:
        raise ValueError(f"unknown planner {name!r}; choose one of {', '.join(sorted(_REGISTRY))}")
    planner = _REGISTRY[name](**kwargs)
    planner.name = name
    return planner


def unvisited(state: CycleState) -> np.ndarray:
    """Indices of the candidates not visited yet."""
    return np.flatnonzero(~state.visited)


def _load_builtin() -> None:
    # Importing the planner modules registers them; the learned planners live one layer up.
    import importlib

    for module in ("sslnbv.planners.simple", "sslnbv.planners.oracle",
                   "sslnbv.planners.voxel", "sslnbv.learning.planner"):
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as err:
            if err.name != module:
                raise
