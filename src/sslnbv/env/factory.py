"""Building cycles: a plant at a placement in a scenario, simulated or replayed."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sslnbv.env.cycle import ReconstructionCycle
from sslnbv.world.ground_truth import ground_truth_cloud
from sslnbv.world.mesh import PlantMesh
from sslnbv.world.plants import plant_label
from sslnbv.world.scenarios import Scenario
from sslnbv.world.sources import DatasetSource, SimulatedSource, ViewSource


def load_plant_model(plant: str, units: str | None = None) -> PlantMesh:
    """A built-in plant id, ``toy``, or a mesh file (see :mod:`sslnbv.world.plants`)."""
    from sslnbv.world.plants import load_plant

    return load_plant(plant, units=units)


@dataclass
class CycleFactory:
    """Makes reconstruction cycles of a scenario on a set of plants.

    Called with a generator it draws a plant and a placement at random (section 2.2: a
    new random plant and pose for every cycle). With ``dataset`` set, views are replayed
    from pre-collected captures instead of being simulated.
    """

    scenario: Scenario
    plants: tuple[str, ...]
    dataset: Path | None = None
    units: str | None = None
    _meshes: dict[str, PlantMesh] = field(default_factory=dict, repr=False)
    _ground_truths: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if not self.plants:
            raise ValueError("a cycle factory needs at least one plant")

    def __call__(self, rng: np.random.Generator) -> ReconstructionCycle:
        plant = str(rng.choice(self.plants))
        if self.dataset is not None:
            placement = str(rng.choice(dataset_placements(self.dataset, plant)))
            return self.replay(plant, placement)
        return self.simulate(plant, self.scenario.sample_placement(rng), rng)

    def simulate(self, plant: str, placement, rng: np.random.Generator) -> ReconstructionCycle:
        """A simulated cycle of ``plant`` at ``placement`` (a :class:`Placement`)."""
        return ReconstructionCycle(self.source(plant, placement, rng), self.scenario.n_views)

    def source(self, plant: str, placement, rng: np.random.Generator) -> ViewSource:
        mesh = self.mesh(plant)
        gt = None
        if not self.scenario.ground_truth_from_views:
            if plant not in self._ground_truths:
                self._ground_truths[plant] = ground_truth_cloud(
                    mesh, self.scenario.processing.voxel_size_m)
            gt = self._ground_truths[plant]
        return SimulatedSource(mesh, self.scenario, placement, rng, gt)

    def replay(self, plant: str, placement: str) -> ReconstructionCycle:
        assert self.dataset is not None
        source = DatasetSource(self.dataset, plant, placement, self.scenario)
        return ReconstructionCycle(source, self.scenario.n_views)

    def mesh(self, plant: str) -> PlantMesh:
        if plant not in self._meshes:
            self._meshes[plant] = load_plant_model(plant, self.units)
        return self._meshes[plant]


def dataset_placements(root: Path, plant: str) -> list[str]:
    """The placement directories a dataset holds for ``plant``."""
    d = Path(root) / plant_label(plant)
    found = sorted(p.name for p in d.iterdir() if p.is_dir()) if d.is_dir() else []
    if not found:
        raise FileNotFoundError(f"dataset {root} has no captures of plant {plant!r}")
    return found
