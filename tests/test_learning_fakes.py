"""A fake view source under the real reconstruction cycle, for the learning tests.

Each of the M views of a fake plant (a random cloud) sees a fixed random subset of its
points, exactly, so Eq. 2 with a tiny delta is set intersection and no rendering is
needed. The cycle is the real :class:`ReconstructionCycle`, so the trainers meet the same
code as in a real run. Imported by the other ``test_learning_*`` files.
"""

from __future__ import annotations

import numpy as np

from sslnbv.env import ReconstructionCycle
from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.geometry.pose import Pose


class FakeSource:
    """A :class:`~sslnbv.world.sources.ViewSource` of a random point plant."""

    delta_m = 1e-6
    workspace_bounds_m = None
    grid_shape = None

    def __init__(self, rng: np.random.Generator, n_candidates: int = 6, n_plant: int = 200,
                 n_view: int = 60) -> None:
        self.plant = rng.uniform(-0.2, 0.2, (n_plant, 3)) + rng.uniform(-0.1, 0.1, 3)
        self.views = [rng.choice(n_plant, n_view, replace=False) for _ in range(n_candidates)]
        self.candidates = tuple(Pose(np.array([float(i), 0.0, 0.0]), np.array([0, 0, 0, 1.0]))
                                for i in range(n_candidates))
        self.camera = CameraIntrinsics(width_px=16, height_px=12)

    def capture(self, view: int) -> np.ndarray:
        return self.plant[self.views[view]]

    def ground_truth(self) -> np.ndarray:
        return self.plant


def FakeCycle(rng: np.random.Generator, label: str = "share", **source_kw) -> ReconstructionCycle:  # noqa: N802 - reads as the type it builds
    """The real cycle (10 views) over a :class:`FakeSource`."""
    return ReconstructionCycle(FakeSource(rng, **source_kw), 10, label)


def fake_factory(rng: np.random.Generator) -> ReconstructionCycle:
    """``env_factory``: a new random fake plant each call."""
    return FakeCycle(rng)


def test_fake_cycle_measures_ig_and_ratio():
    cycle = FakeCycle(np.random.default_rng(0))
    views = cycle.source.views
    state = cycle.reset(0)
    assert state.ig == [1.0] and state.recon_ratio[0] == 60 / 200
    expected = cycle.candidate_ig(1)
    overlap = len(np.intersect1d(views[0], views[1]))
    assert expected == (60 - overlap) / 60
    state = cycle.step(1)
    assert state.ig[-1] == expected and state.visited.sum() == 2
    assert len(state.accumulated) == len(np.union1d(views[0], views[1]))


def test_fake_factory_is_reproducible():
    a = fake_factory(np.random.default_rng(5)).source.plant
    b = fake_factory(np.random.default_rng(5)).source.plant
    assert np.array_equal(a, b)
