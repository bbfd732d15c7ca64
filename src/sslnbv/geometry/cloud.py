"""Point-cloud processing (section 2.1.3): cleaning, VoxelGrid, range filter, SOR, PLY I/O,
and the fixed-size random sample a network or an RL agent sees (section 2.2.3).

Clouds are plain ``(n, 3) float64`` arrays in metres; functions return new arrays.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

EMPTY = np.zeros((0, 3))


def as_cloud(points: np.ndarray) -> np.ndarray:
    """A clean (n, 3) float64 copy: rows with NaN or inf are dropped, empty input allowed."""
    p = np.asarray(points, dtype=np.float64)
    if p.size == 0:
        return EMPTY.copy()
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"a point cloud must be an (n, 3) array, got shape {p.shape}")
    return p[np.all(np.isfinite(p), axis=1)]


def sample_points(cloud: np.ndarray, n_points: int, rng: np.random.Generator) -> np.ndarray:
    """Resize a cloud to exactly ``n_points`` by random choice (section 2.2.3).

    Parameters
    ----------
    cloud : (n, 3) or (n, 3 + c) float
        Accumulated point cloud P^a_t, optionally with c per-point channels beside each
        point's coordinates (a network's organ channels): a row is drawn whole, so a
        channel stays with its point.
    n_points : int
        Points to return.
    rng : numpy Generator
        Source of the random choice; the same draws whatever the width of a row.

    Returns
    -------
    (n_points, 3) or (n_points, 3 + c) float32
        Points drawn without replacement when n >= n_points, with replacement otherwise.
        An empty cloud (P^a = {} at the start of learning, section 2.1.1) gives zeros.
    """
    cloud = np.asarray(cloud)
    cloud = cloud if cloud.ndim == 2 and cloud.shape[1] >= 3 else cloud.reshape(-1, 3)
    n = len(cloud)
    if n == 0:
        return np.zeros((n_points, cloud.shape[1]), dtype=np.float32)
    idx = rng.choice(n, size=n_points, replace=n < n_points)
    return cloud[idx].astype(np.float32)


def voxel_downsample(points: np.ndarray, voxel_size_m: float) -> np.ndarray:
    """VoxelGrid filter: one point per occupied voxel, the mean of the points inside it.

    Parameters
    ----------
    points : (n, 3) float
    voxel_size_m : float
        Edge of the cubic voxels (0.003 m in simulation, 0.01 m real-world).

    Returns
    -------
    (k, 3) float, k <= n, in voxel order.
    """
    p = as_cloud(points)
    if voxel_size_m <= 0:
        raise ValueError(f"voxel_size_m must be positive, got {voxel_size_m}")
    if len(p) == 0:
        return p
    keys = np.floor(p / voxel_size_m).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    order = np.argsort(flat, kind="stable")
    flat_sorted = flat[order]
    starts = np.flatnonzero(np.r_[True, flat_sorted[1:] != flat_sorted[:-1]])
    counts = np.diff(np.r_[starts, len(flat_sorted)])
    sums = np.add.reduceat(p[order], starts, axis=0)
    return sums / counts[:, None]


def range_filter(
    points: np.ndarray, origin_m: np.ndarray, min_m: float, max_m: float
) -> np.ndarray:
    """Keep points whose distance to ``origin_m`` lies in ``[min_m, max_m]`` (RangeFilter)."""
    p = as_cloud(points)
    d = np.linalg.norm(p - np.asarray(origin_m, dtype=np.float64), axis=1)
    return p[(d >= min_m) & (d <= max_m)]


def query_workers() -> int:
    """Threads of a k-d tree query (SciPy's ``workers``): ``OMP_NUM_THREADS`` where it is
    set, the knob that limits torch and BLAS too, else every core (-1).

    A process pool with one worker per core sets it to 1 in its workers, so a query does
    not start as many threads as there are cores in each of them.
    """
    try:
        return max(int(os.environ.get("OMP_NUM_THREADS", "")), 1)
    except ValueError:  # unset, empty, or a nested list such as "2,1"
        return -1


def statistical_outlier_removal(
    points: np.ndarray, n_neighbors: int = 20, std_ratio: float = 2.0
) -> np.ndarray:
    """Statistical Outlier Removal: drop points whose mean distance to their
    ``n_neighbors`` nearest neighbours exceeds the cloud's mean by ``std_ratio`` sigmas."""
    from scipy.spatial import cKDTree

    p = as_cloud(points)
    if len(p) <= n_neighbors:
        return p
    dist, _ = cKDTree(p).query(p, k=n_neighbors + 1, workers=query_workers())
    mean_d = dist[:, 1:].mean(axis=1)
    return p[mean_d <= mean_d.mean() + std_ratio * mean_d.std()]


def read_ply(path: str | Path) -> np.ndarray:
    """Points of a PLY/PCD/XYZ file as (n, 3) float64 (NaN rows dropped)."""
    import open3d as o3d

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"point cloud file not found: {path}")
    pcd = o3d.io.read_point_cloud(path)
    return as_cloud(np.asarray(pcd.points))


def write_ply(path: str | Path, points: np.ndarray) -> None:
    """Write (n, 3) points as a binary PLY file (an empty cloud writes a valid empty file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    p = as_cloud(points).astype(np.float32)
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(p)}\nproperty float x\nproperty float y\nproperty float z\n"
        "end_header\n"
    )
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(header.encode("ascii"))
            f.write(p.tobytes())
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
