"""The simulated depth camera (section 2.1.3): Open3D ray casting, noise, processing."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.geometry.cloud import (
    as_cloud,
    range_filter,
    statistical_outlier_removal,
    voxel_downsample,
)
from sslnbv.geometry.pose import Pose
from sslnbv.world.mesh import PlantMesh


@dataclass(frozen=True)
class NoiseModel:
    """Depth-sensor artefacts; off in S1/S2, on in RW (section 2.2.2).

    Axial noise follows the common structured-light model of Nguyen et al. (2012),
    ``sigma(z) = a + b (z - z0)^2`` (docs/references.md, "Depth sensor").
    """

    axial_sigma_m: float = 0.0012
    """Constant term a of the axial noise."""
    axial_quadratic: float = 0.0019
    """Quadratic term b of the axial noise, per m^2."""
    axial_z0_m: float = 0.4
    """Depth z0 of the minimum noise."""
    flying_pixel_prob: float = 0.5
    """Chance that a pixel on a depth edge returns a depth between the two surfaces."""
    edge_jump_m: float = 0.02
    """Depth difference to a neighbour that marks a depth edge."""
    dropout_prob: float = 0.02
    """Chance that a valid pixel returns nothing."""


@dataclass(frozen=True)
class Processing:
    """Point-cloud processing after capture (section 2.1.3).

    Simulation: VoxelGrid 3 mm only. Real world (RW): RangeFilter, Statistical Outlier
    Removal, then VoxelGrid 0.01 m.
    """

    voxel_size_m: float = 0.003
    """VoxelGrid edge."""
    range_m: tuple[float, float] | None = None
    """(min, max) distance to the camera kept by the RangeFilter; None: no range filter."""
    sor_neighbors: int = 0
    """Neighbours of the Statistical Outlier Removal; 0: no SOR."""
    sor_std_ratio: float = 2.0
    """SOR threshold in standard deviations."""

    def apply(self, points: np.ndarray, camera_origin_m: np.ndarray | None) -> np.ndarray:
        """The filters in order; without a camera origin (a cloud merged from several
        views, filtered once more as in section 2.3.1) the range filter is skipped."""
        p = as_cloud(points)
        if self.range_m is not None and camera_origin_m is not None:
            p = range_filter(p, camera_origin_m, *self.range_m)
        if self.sor_neighbors > 0:
            p = statistical_outlier_removal(p, self.sor_neighbors, self.sor_std_ratio)
        return voxel_downsample(p, self.voxel_size_m)


class RaycastScene:
    """A placed plant mesh in an Open3D ``RaycastingScene`` (built once per placement)."""

    def __init__(self, vertices_m: np.ndarray, triangles: np.ndarray) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(vertices_m, dtype=np.float32)),
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(triangles, dtype=np.uint32)),
        )

    def depth_image(self, camera: CameraIntrinsics, pose: Pose) -> np.ndarray:
        """(h, w) depth along the optical axis in metres; ``inf`` where nothing is hit."""
        o3d = self._o3d
        # Open3D builds the same rays as `camera_rays` (pixel centres, unit depth) in C++,
        # ten times faster than NumPy on this path.
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            o3d.core.Tensor(camera.matrix), o3d.core.Tensor(np.linalg.inv(pose.matrix)),
            camera.width_px, camera.height_px)
        hit = self.scene.cast_rays(rays, nthreads=0)
        return hit["t_hit"].numpy().reshape(camera.height_px, camera.width_px)


@dataclass(frozen=True)
class DepthFrame:
    """One depth image as a sensor returns it: the image, its intrinsics and the camera
    pose (camera-to-world, optical frame) at which it was taken.

    ``intrinsics`` is a :class:`CameraIntrinsics` or a (3, 3) matrix K as in a ROS
    ``CameraInfo`` (pixel centres at integer coordinates).
    """

    depth_m: np.ndarray
    """(h, w) depth along the optical axis in metres; inf, NaN or 0 where nothing is seen."""
    intrinsics: CameraIntrinsics | np.ndarray
    pose: Pose

    def camera_points(self) -> np.ndarray:
        """Camera-frame points of the pixels with a valid depth (inside the clip range of a
        :class:`CameraIntrinsics`, positive for a K matrix)."""
        d = np.asarray(self.depth_m, dtype=np.float64).reshape(-1)
        cam = self.intrinsics
        if isinstance(cam, CameraIntrinsics):
            if d.size != cam.width_px * cam.height_px:
                raise ValueError(f"depth image of {d.size} pixels for a "
                                 f"{cam.width_px}x{cam.height_px} camera")
            directions, near, far = cam.pixel_directions(), cam.near_m, cam.far_m
        else:
            directions, near, far = _k_directions(np.asarray(cam), self.depth_m.shape), 0.0, np.inf
        valid = np.isfinite(d) & (d > 0) & (d >= near) & (d <= far)
        return directions[valid] * d[valid, None]

    def points(self) -> np.ndarray:
        """World-frame points of the valid pixels."""
        return self.pose.transform(self.camera_points())


@dataclass(frozen=True)
class CloudFrame:
    """A point cloud in the camera frame and the camera pose it was taken at (a ROS
    ``PointCloud2`` with its transform)."""

    camera_points_m: np.ndarray
    pose: Pose

    def points(self) -> np.ndarray:
        """World-frame points (rows with NaN dropped)."""
        return self.pose.transform(as_cloud(self.camera_points_m))


def _k_directions(k: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    if k.shape != (3, 3) or len(shape) != 2:
        raise ValueError(f"need a 3x3 K and a 2-D depth image, got {k.shape} and {shape}")
    v, u = np.mgrid[0:shape[0], 0:shape[1]]
    x = (u.ravel() - k[0, 2]) / k[0, 0]
    y = (v.ravel() - k[1, 2]) / k[1, 1]
    return np.stack([x, y, np.ones(x.size)], axis=1)


def add_noise(depth_m: np.ndarray, noise: NoiseModel, rng: np.random.Generator) -> np.ndarray:
    """Apply flying pixels, axial Gaussian noise and dropout to a depth image."""
    d = depth_m.copy()
    finite = np.isfinite(d)
    # flying pixels: mix of the two depths across an edge (horizontal neighbours)
    fill = np.where(finite, d, np.nan)
    left, right = fill[:, :-1], fill[:, 1:]
    with np.errstate(invalid="ignore"):
        edge = np.abs(left - right) > noise.edge_jump_m
    edge |= np.isfinite(left) ^ np.isfinite(right)
    fly = edge & (rng.random(edge.shape) < noise.flying_pixel_prob)
    near = np.fmin(left, right)
    far = np.where(np.isfinite(np.fmax(left, right)), np.fmax(left, right), near + 0.1)
    mix = near + rng.random(edge.shape) * (far - near)
    d[:, 1:] = np.where(fly, mix, d[:, 1:])
    finite = np.isfinite(d)
    sigma = noise.axial_sigma_m + noise.axial_quadratic * (d - noise.axial_z0_m) ** 2
    d = np.where(finite, d + rng.standard_normal(d.shape) * np.where(finite, sigma, 0.0), d)
    d[rng.random(d.shape) < noise.dropout_prob] = np.inf
    return d


@dataclass
class DepthCamera:
    """A simulated RGB-D camera: ray casting, optional noise, then processing."""

    intrinsics: CameraIntrinsics
    processing: Processing
    noise: NoiseModel | None = None

    def frame(self, scene: RaycastScene, pose: Pose,
              rng: np.random.Generator | None = None) -> DepthFrame:
        """The raw (noisy where the camera has noise) depth image seen from ``pose``."""
        depth = scene.depth_image(self.intrinsics, pose)
        if self.noise is not None:
            if rng is None:
                raise ValueError("a noisy camera needs an rng (numpy Generator)")
            depth = add_noise(depth, self.noise, rng)
        return DepthFrame(depth, self.intrinsics, pose)

    def capture(self, scene: RaycastScene, pose: Pose,
                rng: np.random.Generator | None = None) -> np.ndarray:
        """P^c: the processed world-frame cloud seen from ``pose`` (may be empty)."""
        return self.processing.apply(self.frame(scene, pose, rng).points(), pose.position_m)


class SimulatedCamera:
    """The simulator as a robot sensor (:class:`sslnbv.world.robot.Sensor`): it moves
    exactly where it is told and returns raw depth frames of a ray-cast scene."""

    def __init__(self, camera: DepthCamera, scene: RaycastScene,
                 rng: np.random.Generator | None = None) -> None:
        self.camera, self.scene, self._rng = camera, scene, rng
        self._pose: Pose | None = None

    def move_to(self, pose: Pose) -> None:
        self._pose = pose

    def capture(self) -> DepthFrame:
        if self._pose is None:
            raise RuntimeError("capture before the first move_to")
        return self.camera.frame(self.scene, self._pose, self._rng)


def place_mesh(plant: PlantMesh, offset_m: ArrayLike, theta_deg: float) -> np.ndarray:
    """Vertices of ``plant`` rotated by ``theta_deg`` about z, then translated by ``offset_m``."""
    return place_points(plant.vertices, offset_m, theta_deg)


def place_points(points: np.ndarray, offset_m: ArrayLike, theta_deg: float) -> np.ndarray:
    """(n, 3) points rotated about the z axis by ``theta_deg`` and then translated."""
    c, s = np.cos(np.radians(theta_deg)), np.sin(np.radians(theta_deg))
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return np.asarray(points) @ rot.T + np.asarray(offset_m, dtype=np.float64)
