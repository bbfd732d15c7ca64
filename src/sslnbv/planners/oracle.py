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
        scores = np.array([self.score(int(v)) for v in views])
        return int(views[int(np.argmax(scores))])


@register_planner("oracle")
class OraclePlanner(GreedyPlanner):
    """Greedy on the ground-truth coverage a view adds: the upper bound of any planner
    that picks one view at a time."""

    def score(self, view: int) -> float:
        return self.cycle.coverage_gain(view)


@register_planner("ig-oracle")
class IGOraclePlanner(GreedyPlanner):
    """Greedy on the true self-supervised IG of Eq. (2): what a perfect IG predictor
    would reach, the ceiling of SSL-NBV and PC-NBV."""

    def score(self, view: int) -> float:
        return self.cycle.candidate_ig(view)
