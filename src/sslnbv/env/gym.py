"""The reconstruction cycle as a ``gymnasium.Env``, so RL libraries plug in.

Actions are candidate indices (``Discrete(M)``); the observation is a fixed-size random
sample of P^a plus the view-selection state V; the reward is the measured IG of Eq. (2).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sslnbv.env.cycle import CycleState, ReconstructionCycle
from sslnbv.geometry.cloud import sample_points

WORLD_M = 10.0
"""Bound of the observation box: points lie within 10 m of the world origin."""


class NBVEnv(gym.Env):
    """One reconstruction cycle per episode; a new plant and pose at every reset."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, make_cycle: Callable[[np.random.Generator], ReconstructionCycle],
                 n_candidates: int, n_points: int = 512) -> None:
        self.make_cycle, self.n_points = make_cycle, n_points
        self.action_space = spaces.Discrete(n_candidates)
        self.observation_space = spaces.Dict({
            "points": spaces.Box(-WORLD_M, WORLD_M, (n_points, 3), np.float32),
            "view_state": spaces.MultiBinary(n_candidates),
        })
        self.cycle: ReconstructionCycle | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.cycle = self.make_cycle(self.np_random)
        start = (options or {}).get("start_view")
        if start is None:
            start = int(self.np_random.integers(self.cycle.n_candidates))
        self._moves = 0
        state = self.cycle.reset(int(start))
        return self._obs(state), self._info(state, invalid=False)

    def step(self, action: int):
        assert self.cycle is not None, "call reset() first"
        state = self.cycle.state
        invalid = bool(state.visited[int(action)])
        if not invalid:  # a revisit captures nothing new: reward 0, the cycle goes on
            state = self.cycle.step(int(action))
        self._moves += 1
        reward = 0.0 if invalid else state.ig[-1]
        terminated = self._moves >= self.cycle.n_views - 1
        return self._obs(state), reward, terminated, False, self._info(state, invalid)

    def _obs(self, state: CycleState) -> dict[str, np.ndarray]:
        return {"points": sample_points(state.accumulated, self.n_points, self.np_random),
                "view_state": state.visited.astype(np.int8)}

    @staticmethod
    def _info(state: CycleState, invalid: bool) -> dict[str, Any]:
        r = state.recon_ratio[-1] if state.recon_ratio else None
        return {"recon_ratio": r, "views": list(state.history), "invalid_action": invalid}
