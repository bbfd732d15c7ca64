"""A test double of the reconstruction cycle for the learning tests (no rendering).

Each of the M views of a fake plant (a random cloud) sees a fixed random subset of its
points, exactly, so Eq. 2 with a tiny delta is set intersection. Imported by the other
``test_learning_*`` files; the checks here keep the double honest.
"""

from __future__ import annotations

import numpy as np

from sslnbv.env import CycleState


class FakeCycle:
    """Same interface as ``ReconstructionCycle`` for what the trainers and planners use."""

    delta_m = 1e-6

    def __init__(self, rng: np.random.Generator, n_candidates: int = 6, n_plant: int = 200,
                 n_view: int = 60) -> None:
        self.plant = rng.uniform(-0.2, 0.2, (n_plant, 3)) + rng.uniform(-0.1, 0.1, 3)
        self.views = [rng.choice(n_plant, n_view, replace=False) for _ in range(n_candidates)]
        self.n_candidates = n_candidates
        self.ground_truth = self.plant
        self.captures = 0

    def capture(self, view: int) -> np.ndarray:
        self.captures += 1
        return self.plant[self.views[view]]

    def reset(self, start_view: int) -> CycleState:
        self.state = CycleState(np.zeros((0, 3)), np.zeros(self.n_candidates, dtype=bool))
        return self.step(start_view)

    def _fresh(self, cloud: np.ndarray) -> np.ndarray:
        acc = self.state.accumulated
        if len(acc) == 0:
            return cloud
        d = np.linalg.norm(cloud[:, None, :] - acc[None, :, :], axis=-1).min(axis=1)
        return cloud[d > self.delta_m]

    def candidate_ig(self, view: int) -> float:
        cloud = self.capture(view)
        return len(self._fresh(cloud)) / len(cloud)

    def step(self, view: int) -> CycleState:
        if self.state.visited[view]:
            raise ValueError(f"view {view} was already visited")
        cloud = self.capture(view)
        fresh = self._fresh(cloud)
        s = self.state
        s.ig.append(len(fresh) / len(cloud))
        s.accumulated = np.vstack([s.accumulated, fresh])
        s.visited[view] = True
        s.history.append(view)
        s.recon_ratio.append(len(s.accumulated) / len(self.plant))
        return s


def fake_factory(rng: np.random.Generator) -> FakeCycle:
    """``env_factory``: a new random fake plant each call."""
    return FakeCycle(rng)


def test_fake_cycle_measures_ig_and_ratio():
    cycle = FakeCycle(np.random.default_rng(0))
    state = cycle.reset(0)
    assert state.ig == [1.0] and state.recon_ratio[0] == 60 / 200
    expected = cycle.candidate_ig(1)
    overlap = len(np.intersect1d(cycle.views[0], cycle.views[1]))
    assert expected == (60 - overlap) / 60
    state = cycle.step(1)
    assert state.ig[-1] == expected and state.visited.sum() == 2
    assert len(state.accumulated) == len(np.union1d(cycle.views[0], cycle.views[1]))


def test_fake_factory_is_reproducible():
    a = fake_factory(np.random.default_rng(5)).plant
    b = fake_factory(np.random.default_rng(5)).plant
    assert np.array_equal(a, b)
