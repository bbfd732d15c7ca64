"""A scripted fake robot, written as a user's driver module would be (not part of the
package): it is loaded by ``--sensor fake_robot:make_robot`` (or by its file path).

It stands a toy plant where each cycle asks, lands a few millimetres off the commanded
pose, reports the pose it really reached with each depth frame, and drops frames: every
fifth capture returns nothing and every seventh times out.
"""

from __future__ import annotations

import numpy as np

from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.geometry.pose import Pose
from sslnbv.world.ground_truth import ground_truth_cloud
from sslnbv.world.mesh import toy_plant
from sslnbv.world.scenarios import Placement, Scenario
from sslnbv.world.sensor import DepthFrame, RaycastScene, place_mesh, place_points

ROTATION_NOISE = 0.002
"""Quaternion jitter of a move (about 0.2 degrees)."""


class FakeRobot:
    """A camera on a fake arm in front of a toy plant."""

    def __init__(self, scenario: Scenario, seed: int = 0,
                 position_noise_m: float = 0.002) -> None:
        self.plant = toy_plant(n_leaves=12, height_m=0.45, seed=1)
        self.camera = CameraIntrinsics(width_px=160, height_px=120)
        self.rng = np.random.default_rng(seed)
        self.position_noise_m = position_noise_m
        self.local_truth = ground_truth_cloud(self.plant, scenario.processing.voxel_size_m)
        self.pose: Pose | None = None
        self.moves = self.captures = self.dropped = 0
        self.begin_cycle("toy", Placement(scenario.plant_base_m, 0.0))

    def begin_cycle(self, plant: str, placement: Placement) -> None:
        self.placement = placement
        self.scene = RaycastScene(place_mesh(self.plant, placement.offset_m,
                                             placement.theta_deg), self.plant.triangles)

    def move_to(self, pose: Pose) -> None:
        self.moves += 1
        jitter = self.rng.normal(0.0, ROTATION_NOISE, 4)
        self.pose = Pose(pose.position_m + self.rng.normal(0.0, self.position_noise_m, 3),
                         pose.quaternion_xyzw + jitter)

    def capture(self) -> DepthFrame | None:
        assert self.pose is not None, "capture before move_to"
        self.captures += 1
        if self.captures % 7 == 0:
            self.dropped += 1
            raise TimeoutError("no frame from the camera within 1 s")
        if self.captures % 5 == 0:
            self.dropped += 1
            return None
        return DepthFrame(self.scene.depth_image(self.camera, self.pose), self.camera,
                          self.pose)

    def ground_truth(self) -> np.ndarray:
        return place_points(self.local_truth, self.placement.offset_m,
                            self.placement.theta_deg)


def make_robot(scenario: Scenario) -> FakeRobot:
    """The ``--sensor`` factory."""
    return FakeRobot(scenario)
