"""Where a cycle's views come from: the simulator, a robot, or pre-collected captures.

A :class:`ViewSource` is the only thing the environment needs from the world. The
simulator and a real robot are both drivers of the sensor protocol of
:mod:`sslnbv.world.robot`, wrapped in a :class:`~sslnbv.world.robot.SensorSource`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.geometry.cloud import read_ply
from sslnbv.geometry.pose import Pose
from sslnbv.world.ground_truth import ground_truth_cloud, ground_truth_organs
from sslnbv.world.mesh import PlantMesh
from sslnbv.world.plants import plant_label
from sslnbv.world.robot import SensorSource, as_stored, merge_views
from sslnbv.world.scenarios import Placement, Scenario
from sslnbv.world.sensor import DepthCamera, RaycastScene, SimulatedCamera, place_mesh, place_points


@runtime_checkable
class ViewSource(Protocol):
    """Captures at candidate views of one plant placement, and what planners need to know
    about them."""

    candidates: tuple[Pose, ...]
    camera: CameraIntrinsics
    delta_m: float

    @property
    def workspace_bounds_m(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(lo, hi) corners of the box the plant stands in (the Voxel-NBV map), if known."""
        ...

    @property
    def grid_shape(self) -> tuple[int, int] | None:
        """(n_angles, n_heights) where the candidates are a cylinder grid, else None."""
        ...

    def capture(self, view: int) -> np.ndarray:
        """P^c at candidate ``view``: processed (n, 3) world-frame points, maybe empty."""
        ...

    def ground_truth(self) -> np.ndarray | None:
        """P^o for evaluation, or None where no ground truth exists (a live robot)."""
        ...

    # Optional: ``ground_truth_organs() -> (|P^o|,) int or None``, the organ
    # (sslnbv.world.mesh.ORGANS) of each point of P^o, for R per organ.


class SimulatedSource(SensorSource):
    """A plant at a placement in front of the simulated camera of a scenario."""

    def __init__(self, plant: PlantMesh, scenario: Scenario, placement: Placement,
                 rng: np.random.Generator, ground_truth_local: np.ndarray | None = None,
                 ground_truth_organs: np.ndarray | None = None) -> None:
        self.plant, self.placement = plant, placement
        self.sensor = DepthCamera(scenario.camera, scenario.processing, scenario.noise)
        self.scene = RaycastScene(place_mesh(plant, placement.offset_m, placement.theta_deg),
                                  plant.triangles)
        super().__init__(SimulatedCamera(self.sensor, self.scene, rng), scenario)
        self._gt_local = ground_truth_local
        self._gt_organs = ground_truth_organs

    def _ground_truth_local(self) -> np.ndarray:
        if self._gt_local is None:
            self._gt_local = ground_truth_cloud(self.plant, self.processing.voxel_size_m)
        return self._gt_local

    def ground_truth(self) -> np.ndarray | None:
        if self.scenario.ground_truth_from_views:
            return super().ground_truth()
        p = self.placement
        return as_stored(place_points(self._ground_truth_local(), p.offset_m, p.theta_deg))

    def ground_truth_organs(self) -> np.ndarray | None:
        """The organ of each point of :meth:`ground_truth` (None where P^o is merged from
        the views: RW)."""
        if self.scenario.ground_truth_from_views:
            return None
        if self._gt_organs is None:
            self._gt_organs = ground_truth_organs(self.plant, self._ground_truth_local(),
                                                  self.processing.voxel_size_m)
        return self._gt_organs


class DatasetSource:
    """Replays one plant placement of a pre-collected dataset (docs/dataset-format.md)."""

    def __init__(self, root: str | Path, plant: str, placement: str, scenario: Scenario) -> None:
        from sslnbv.world.scenarios import read_views_file

        self.dir = Path(root) / plant_label(plant) / placement
        if not self.dir.is_dir():
            raise FileNotFoundError(f"dataset has no captures for {plant}/{placement}: {self.dir}")
        self.candidates = read_views_file(Path(root) / "views.json")
        self.scenario = scenario
        self.camera, self.delta_m = scenario.camera, scenario.delta_m
        self.workspace_bounds_m = scenario.workspace_bounds_m
        self.grid_shape = scenario.grid_for(self.candidates)
        self._cache: dict[int, np.ndarray] = {}

    def capture(self, view: int) -> np.ndarray:
        if view not in self._cache:
            path = self.dir / f"view_{view}.ply"
            self._cache[view] = read_ply(path) if path.is_file() else np.zeros((0, 3))
        return self._cache[view]

    def ground_truth(self) -> np.ndarray:
        path = self.dir / "ground_truth.ply"
        if path.is_file():
            return read_ply(path)
        return merge_views([self.capture(i) for i in range(len(self.candidates))],
                           self.scenario.processing)
