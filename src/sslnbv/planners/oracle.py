"""Upper bounds beyond the paper: greedy planners that know what a view would bring."""

from __future__ import annotations

import numpy as np

from sslnbv.env.cycle import CycleState
from sslnbv.planners.base import Planner, register_planner, unvisited


class GreedyPlanner(Planner):
    """Captures every unvisited candidate and takes the one with the best score."""

    def score(self, view: int) -> float:
        raise NotImplementedError

    def select(self, state: CycleState) -> int:
        views = unvisited(state)
        gains = np.full(len(state.visited), np.nan)
        gains[views] = [self.score(int(v)) for v in views]
        return self.choose(state, gains)


@register_planner("oracle")
class OraclePlanner(GreedyPlanner):
    """Greedy on the ground-truth coverage a view adds: the upper bound of any planner
    that picks one view at a time."""

    gain_label = "true coverage gain (share of P^o)"

    def score(self, view: int) -> float:
        return self.cycle.coverage_gain(view)


@register_planner("ig-oracle")
class IGOraclePlanner(GreedyPlanner):
    """Greedy on the true value of the cycle's IG label (Eq. 2's share by default; any
    label of :mod:`sslnbv.geometry.metrics` with ``--label``): what a perfect predictor of
    that label would reach, the ceiling of an SSL-NBV trained on it."""

    gain_label = "true IG label"

    def score(self, view: int) -> float:
        return self.cycle.candidate_label(view)
