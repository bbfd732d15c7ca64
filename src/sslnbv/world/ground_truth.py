"""The complete point cloud P^o used for evaluation only (section 2.3.1), and the organ of
each of its points."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from sslnbv.geometry.cloud import voxel_downsample
from sslnbv.world.mesh import PlantMesh, triangle_areas


def sample_surface(vertices: np.ndarray, triangles: np.ndarray, n_points: int,
                   rng: np.random.Generator) -> np.ndarray:
    """(n_points, 3) points drawn uniformly (by area) on a triangle mesh's surface."""
    return sample_surface_triangles(vertices, triangles, n_points, rng)[0]


def sample_surface_triangles(vertices: np.ndarray, triangles: np.ndarray, n_points: int,
                             rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """:func:`sample_surface` and the (n_points,) index of each point's triangle."""
    areas = triangle_areas(vertices, triangles)
    if areas.sum() <= 0:
        raise ValueError("the mesh has zero surface area")
    tri = rng.choice(len(triangles), size=n_points, p=areas / areas.sum())
    r1, r2 = rng.random(n_points), rng.random(n_points)
    flip = r1 + r2 > 1.0  # fold the unit square onto the triangle
    r1[flip], r2[flip] = 1.0 - r1[flip], 1.0 - r2[flip]
    a, b, c = (vertices[triangles[tri, i]] for i in range(3))
    return a + r1[:, None] * (b - a) + r2[:, None] * (c - a), tri


def _plant_samples(plant: PlantMesh, voxel_size_m: float, samples_per_voxel_area: float,
                   seed: int) -> tuple[np.ndarray, np.ndarray]:
    n = int(np.ceil(plant.area_m2 / voxel_size_m**2 * samples_per_voxel_area))
    return sample_surface_triangles(plant.vertices, plant.triangles, max(n, 1000),
                                    np.random.default_rng(seed))


def ground_truth_cloud(plant: PlantMesh, voxel_size_m: float = 0.003,
                       samples_per_voxel_area: float = 6.0, seed: int = 0) -> np.ndarray:
    """P^o in the plant's own frame: surface samples, VoxelGrid-downsampled.

    Enough samples are drawn that every voxel a surface crosses receives some
    (``samples_per_voxel_area`` per ``voxel_size_m**2`` of surface). The result is a
    property of the plant, so it is seeded by ``seed`` (default 0) rather than by the
    caller's generator.
    """
    points, _ = _plant_samples(plant, voxel_size_m, samples_per_voxel_area, seed)
    return voxel_downsample(points, voxel_size_m)


def ground_truth_organs(plant: PlantMesh, points_local: np.ndarray, voxel_size_m: float = 0.003,
                        samples_per_voxel_area: float = 6.0, seed: int = 0) -> np.ndarray:
    """(n,) organ index (:data:`~sslnbv.world.mesh.ORGANS`) of each of the (n, 3) points of
    P^o in the plant's frame: that of the surface sample nearest to it (the samples of
    :func:`ground_truth_cloud` with the same arguments, each on a labelled triangle)."""
    samples, tri = _plant_samples(plant, voxel_size_m, samples_per_voxel_area, seed)
    nearest = cKDTree(samples).query(np.asarray(points_local).reshape(-1, 3), k=1)[1]
    return plant.organ[tri[nearest]].astype(np.intp)
