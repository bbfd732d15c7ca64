"""The non-NBV baselines of section 2.2.4: Random and Pre-defined."""

from __future__ import annotations

import numpy as np

from sslnbv.env.cycle import CycleState, ReconstructionCycle
from sslnbv.planners.base import Planner, register_planner, unvisited

ZIGZAG_HEIGHTS: tuple[int, ...] = (0, 1, 2, 1, 0, 1, 2, 1, 0, 1, 2)
"""Height index of a1..a11 in the Pre-defined zigzag {a1h1, a2h2, a3h3, a4h2, a5h1, ...}."""


@register_planner("random")
class RandomPlanner(Planner):
    """A uniformly random unvisited candidate (section 2.2.4, planner 3)."""

    def select(self, state: CycleState) -> int:
        return int(self.rng.choice(unvisited(state)))


def zigzag_views(grid_shape: tuple[int, int]) -> list[int]:
    """Candidate indices of the zigzag over (n_angles, n_heights) (index = a * H + h).

    The height pattern h1 h2 h3 h2 h1 ... is the paper's for 11 angles and 3 heights and
    continues periodically for other grids.
    """
    n_angles, n_heights = grid_shape
    period = max(2 * (n_heights - 1), 1)
    heights = [min(a % period, period - a % period) for a in range(n_angles)]
    return [a * n_heights + h for a, h in enumerate(heights)]


@register_planner("predefined")
class PredefinedPlanner(Planner):
    """The zigzag of 11 views; each cycle visits n of them, drawn without repetition and in
    random order (section 2.2.4, planner 4).

    All n views come from the zigzag, the first one included, as in the paper: a cycle
    starts at the zigzag view of the episode's start angle (so the start stays random
    over episodes and at the angle every other planner starts from), then visits the
    other zigzag views in random order.
    """

    def reset(self, cycle: ReconstructionCycle, rng: np.random.Generator) -> None:
        super().reset(cycle, rng)
        grid = cycle.grid_shape
        if grid is None:
            raise ValueError("the pre-defined planner needs a cylinder candidate grid "
                             "(angles x heights); custom view sets have none")
        self.zigzag = zigzag_views(grid)
        self.n_heights = grid[1]
        self.sequence = list(rng.permutation(self.zigzag))

    def start_view(self, view: int) -> int:
        return self.zigzag[view // self.n_heights]  # index = angle * n_heights + height

    def select(self, state: CycleState) -> int:
        for view in self.sequence:
            if not state.visited[view]:
                return int(view)
        return int(self.rng.choice(unvisited(state)))  # zigzag exhausted (n > 11)
