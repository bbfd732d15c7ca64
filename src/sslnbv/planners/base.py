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
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sslnbv.spec import Spec, option

if TYPE_CHECKING:
    from sslnbv.env.cycle import CycleState, ReconstructionCycle

ENTRY_POINT_GROUP = "sslnbv.planners"
"""Entry points ``name = "module:Factory"``: a planner ``name`` built by ``Factory(**kwargs)``."""


class Planner:
    """Base class: chooses the next view of a cycle from what was observed so far.

    A planner that scores the candidates (a predicted, estimated or true gain) picks by
    :meth:`choose`, which trades the gain against the camera's travel
    (:attr:`move_cost_per_m`) the same way for every such planner.
    """

    name: str = "planner"
    move_cost_per_m: float = 0.0
    """lambda of :func:`movement_utility` (ours, section 4.2; 0: the paper's choice, the
    best gain wherever it is). Set by :func:`make_planner`; no effect on a planner that
    does not score views (Random, Pre-defined)."""
    last_gains: np.ndarray | None = None
    """(M,) score of every candidate at the latest ``select``, NaN at visited views; None
    for a planner that does not score views."""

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

    def choose(self, state: CycleState, gains: np.ndarray) -> int:
        """The unvisited view of best :func:`movement_utility` given (M,) ``gains``
        (values at visited views are ignored); keeps them as :attr:`last_gains`."""
        gains = np.where(state.visited, np.nan, np.asarray(gains, dtype=np.float64))
        self.last_gains = gains
        travel = (self.cycle.path_lengths_m[state.history[-1]] if self.move_cost_per_m
                  else np.zeros(len(gains)))
        return int(np.argmax(movement_utility(gains, state.visited, travel,
                                              self.move_cost_per_m)))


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
    """Build a registered planner; ``kwargs`` go to its constructor (e.g. ``checkpoint``),
    but ``move_cost_per_m`` (default 0) sets its :attr:`Planner.move_cost_per_m`."""
    move_cost_per_m = float(kwargs.pop("move_cost_per_m", 0.0))
    if move_cost_per_m < 0:
        raise ValueError(f"the movement cost must be >= 0, got {move_cost_per_m}")
    planner = planner_factory(name)(**kwargs)
    planner.name = name
    planner.move_cost_per_m = move_cost_per_m
    return planner


@dataclass(frozen=True)
class PlannerSpec(Spec):
    """A planner as every command names it: ``NAME`` or ``NAME@CHECKPOINT`` (a learned
    planner's network: a path, a shipped network's name, or a pattern with ``{fold}``
    for one network per fold), with the options of its choice."""

    name: str = option(flag="planner", choices=planner_names)
    """A registered planner (sslnbv.planners, or another package's entry point); NAME@CKPT
    also gives its checkpoint."""
    checkpoint: str | Path | None = option(None, record="summary")
    """Checkpoint of a learned planner (pcnbv, sslnbv); {fold} in it: each fold's own."""
    votes: int = option(1, low=1, record="both")
    """pcnbv / sslnbv: average the prediction over this many turns of the world
    (full-cylinder view sets: S1, S2)."""
    mirror: bool = option(False, record="both")
    """pcnbv / sslnbv: each vote also predicts on the world's mirror image (S1, S2)."""
    move_cost_per_m: float = option(0.0, low=0.0, flag="move-cost", record="both")
    """lambda per m: a planner that scores views takes gain / best gain - lambda x camera
    path length (0: the paper's choice; :func:`movement_utility`)."""
    device: str | None = option(None, record="key", cli=False)
    """Torch device of a planner that takes one (default: its own choice)."""

    def __post_init__(self) -> None:
        name, at, checkpoint = self.name.strip().partition("@")
        if at and self.checkpoint is not None:
            raise ValueError(f"planner {self.name!r} names a checkpoint and checkpoint="
                             f"{self.checkpoint!r} another: give one")
        check_planner(name)  # "unknown planner ...; choose one of" before the generic check
        object.__setattr__(self, "name", name)
        if at or self.checkpoint is not None:  # one type: text (a path, a name, a pattern)
            object.__setattr__(self, "checkpoint", checkpoint if at else str(self.checkpoint))
        super().__post_init__()

    @property
    def label(self) -> str:
        return f"{self.name}@{self.checkpoint}" if self.checkpoint else self.name

    def fold_checkpoint(self, fold: int) -> str | None:
        """The checkpoint of ``fold`` (``{fold}`` filled in)."""
        return None if self.checkpoint is None else str(self.checkpoint).format(fold=fold)

    def kwargs(self, fold: int = 1) -> dict[str, Any]:
        """What :func:`make_planner` takes for this planner on ``fold``."""
        out: dict[str, Any] = {"move_cost_per_m": self.move_cost_per_m}
        if self.checkpoint is not None:
            out |= {"checkpoint": self.fold_checkpoint(fold), "votes": self.votes,
                    "mirror": self.mirror}
        if self.device is not None:
            out["device"] = self.device
        return out

    def build(self, fold: int = 1) -> Planner:
        return make_planner(self.name, **self.kwargs(fold))


def movement_utility(gains: np.ndarray, visited: np.ndarray, travel_m: np.ndarray,
                     move_cost_per_m: float) -> np.ndarray:
    """Utility of each view: ``g / g_max - lambda * d`` (ours, section 4.2).

    Gains come in each planner's own unit (a share, nats, a log count), so they are
    divided by the best unvisited gain ``g_max`` (where it is positive): lambda = 0.5 /m
    means that a metre of travel costs half of the best view's gain, for any planner.
    With lambda = 0 the choice is the paper's argmax of the gain.

    Parameters
    ----------
    gains : (M,) float
        Each candidate's score.
    visited : (M,) bool
        V_t.
    travel_m : (M,) float
        Path length from the current view to each candidate (:mod:`sslnbv.geometry.path`).
    move_cost_per_m : float
        lambda, per metre.

    Returns
    -------
    (M,) float
        The utility; -inf at visited views.
    """
    visited = np.asarray(visited, dtype=bool)
    if visited.all():
        raise ValueError("every candidate has been visited")
    g = np.asarray(gains, dtype=np.float64)
    best = float(np.max(g[~visited]))
    scale = best if best > 0 else 1.0
    utility = g / scale - move_cost_per_m * np.asarray(travel_m, dtype=np.float64)
    return np.where(visited, -np.inf, utility)


def unvisited(state: CycleState) -> np.ndarray:
    """Indices of the candidates not visited yet."""
    return np.flatnonzero(~state.visited)
