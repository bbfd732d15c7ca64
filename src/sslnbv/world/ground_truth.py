"""The complete point cloud P^o used for evaluation only (section 2.3.1)."""

from __future__ import annotations

import numpy as np

from sslnbv.geometry.cloud import voxel_downsample
from sslnbv.world.mesh import PlantMesh, triangle_areas


def sample_surface(vertices: np.ndarray, triangles: np.ndarray, n_points: int,
                   rng: np.random.Generator) -> np.ndarray:
    """(n_points, 3) points drawn uniformly (by area) on a triangle mesh's surface."""
    areas = triangle_areas(vertices, triangles)
    if areas.sum() <= 0:
        raise ValueError("the mesh has zero surface area")
    tri = rng.choice(len(triangles), size=n_points, p=areas / areas.sum())
    r1, r2 = rng.random(n_points), rng.random(n_points)
    flip = r1 + r2 > 1.0  # fold the unit square onto the triangle
    r1[flip], r2[flip] = 1.0 - r1[flip], 1.0 - r2[flip]
    a, b, c = (vertices[triangles[tri, i]] for i in range(3))
    return a + r1[:, None] * (b - a) + r2[:, None] * (c - a)


def ground_truth_cloud(plant: PlantMesh, voxel_size_m: float = 0.003,
                       samples_per_voxel_area: float = 6.0, seed: int = 0) -> np.ndarray:
    """P^o in the plant's own frame: surface samples, VoxelGrid-downsampled.

    Enough samples are drawn that every voxel a surface crosses receives some
    (``samples_per_voxel_area`` per ``voxel_size_m**2`` of surface). The result is a
    property of the plant, so it is seeded by ``seed`` (default 0) rather than by the
    caller's generator.
    """
    n = int(np.ceil(plant.area_m2 / voxel_size_m**2 * samples_per_voxel_area))
    rng = np.random.default_rng(seed)
    points = sample_surface(plant.vertices, plant.triangles, max(n, 1000), rng)
    return voxel_downsample(points, voxel_size_m)
