"""Where a cycle's views come from: the simulator, or pre-collected captures.

A :class:`ViewSource` is the only thing the environment needs from the world, so a real
robot plugs in by implementing it (see :class:`LiveSensor`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.geometry.cloud import as_cloud, read_ply, voxel_downsample
from sslnbv.geometry.pose import Pose
from sslnbv.world.ground_truth import ground_truth_cloud
from sslnbv.world.mesh import PlantMesh
from sslnbv.world.plants import plant_label
from sslnbv.world.scenarios import Placement, Scenario
from sslnbv.world.sensor import DepthCamera, RaycastScene, place_mesh, place_points


@runtime_checkable
class ViewSource(Protocol):
    """Captures at candidate views of one plant placement."""

    candidates: tuple[Pose, ...]
    camera: CameraIntrinsics
    delta_m: float

    def capture(self, view: int) -> np.ndarray:
        """P^c at candidate ``view``: processed (n, 3) world-frame points, maybe empty."""
        ...

    def ground_truth(self) -> np.ndarray | None:
        """P^o for evaluation, or None where no ground truth exists (a live robot)."""
        ...


def as_stored(points: np.ndarray) -> np.ndarray:
    """Round to float32 as a PLY file stores it, so replays equal the simulator exactly."""
    return np.asarray(points, dtype=np.float32).astype(np.float64)


class SimulatedSource:
    """A plant at a placement in front of the simulated camera of a scenario."""

    def __init__(self, plant: PlantMesh, scenario: Scenario, placement: Placement,
                 rng: np.random.Generator, ground_truth_local: np.ndarray | None = None) -> None:
        self.plant, self.scenario, self.placement = plant, scenario, placement
        self.candidates = scenario.candidates()
        self.camera = scenario.camera
        self.delta_m = scenario.delta_m
        self.sensor = DepthCamera(scenario.camera, scenario.processing, scenario.noise)
        self.scene = RaycastScene(place_mesh(plant, placement.offset_m, placement.theta_deg),
                                  plant.triangles)
        self._rng = rng
        self._gt_local = ground_truth_local
        self._cache: dict[int, np.ndarray] = {}

    def capture(self, view: int) -> np.ndarray:
        # Cached: a view re-captured within a cycle (by an oracle, then by the move) must
        # give the same noisy cloud, as a pre-collected dataset would.
        if view not in self._cache:
            cloud = self.sensor.capture(self.scene, self.candidates[view], self._rng)
            self._cache[view] = as_stored(cloud)
        return self._cache[view]

    def ground_truth(self) -> np.ndarray:
        if self.scenario.ground_truth_from_views:
            return merge_views([self.capture(i) for i in range(len(self.candidates))],
                               self.scenario.processing.voxel_size_m)
        local = self._gt_local
        if local is None:
            local = ground_truth_cloud(self.plant, self.scenario.processing.voxel_size_m)
        p = self.placement
        return as_stored(place_points(local, p.offset_m, p.theta_deg))


def merge_views(clouds: list[np.ndarray], voxel_size_m: float) -> np.ndarray:
    """Approximate P^o by merging filtered views (RW, section 2.3.1)."""
    return as_stored(voxel_downsample(np.vstack([as_cloud(c) for c in clouds]), voxel_size_m))


class DatasetSource:
    """Replays one plant placement of a pre-collected dataset (CONTRACT.md format)."""

    def __init__(self, root: str | Path, plant: str, placement: str, scenario: Scenario) -> None:
        from sslnbv.world.scenarios import read_views_file

        self.dir = Path(root) / plant_label(plant) / placement
        if not self.dir.is_dir():
            raise FileNotFoundError(f"dataset has no captures for {plant}/{placement}: {self.dir}")
        self.candidates = read_views_file(Path(root) / "views.json")
        self.scenario = scenario
        self.camera = scenario.camera
        self.delta_m = scenario.delta_m
        self.voxel_size_m = scenario.processing.voxel_size_m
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
                           self.voxel_size_m)


class LiveSensor:
    """A real robot as a view source: ``move_and_capture(pose) -> (n, 3) world points``.

    Wrap your robot driver (ROS, a vendor SDK) in one callable; the planners and the
    online trainer then run unchanged. There is no ground truth on a live robot.
    """

    def __init__(self, candidates: tuple[Pose, ...], camera: CameraIntrinsics, delta_m: float,
                 move_and_capture, processing=None) -> None:  # noqa: ANN001 - user callable
        self.candidates, self.camera, self.delta_m = candidates, camera, delta_m
        self._move_and_capture = move_and_capture
        self._processing = processing

    def capture(self, view: int) -> np.ndarray:
        pose = self.candidates[view]
        points = as_cloud(self._move_and_capture(pose))
        if self._processing is not None:
            points = self._processing.apply(points, pose.position_m)
        return points

    def ground_truth(self) -> None:
        return None
