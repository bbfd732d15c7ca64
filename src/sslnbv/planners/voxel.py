"""Voxel-NBV: the classic volumetric next-best-view baseline (section 2.2.4, planner 1).

An occupancy grid over the plant's workspace is updated with every observed cloud by
ray casting from the camera; each unvisited candidate is then scored by casting its rays
through the grid and summing an information gain, and the best one is chosen. The paper
follows Burusa et al. (2022); the parameters are those of the authors' later code
(``docs/references.md``, "The authors' later code"), the classic gains of Isler et al.
(2016) are options. The kernels live in :mod:`sslnbv.planners.voxel_kernels`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import partial
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from sslnbv.geometry.camera import CameraIntrinsics, camera_rays
from sslnbv.geometry.pose import Pose
from sslnbv.planners import voxel_kernels as kernels
from sslnbv.planners.base import Planner, register_planner, unvisited

if TYPE_CHECKING:
    import torch

    from sslnbv.env.cycle import CycleState, ReconstructionCycle

MISS_CELL_CLOUD_M = 0.003
"""The point spacing ``VoxelNBVConfig.miss_cell_px`` is given for (the simulated cloud's)."""

GAIN_KINDS: dict[str, int] = {
    "transmittance_entropy": kernels.GAIN_TRANSMITTANCE_ENTROPY,
    "occlusion_aware": kernels.GAIN_OCCLUSION_AWARE,
    "unobserved": kernels.GAIN_UNOBSERVED,
}


@dataclass(frozen=True)
class VoxelNBVConfig:
    """Hyperparameters of Voxel-NBV (paper section 2.2.4; values of the authors' code).

    The workspace and the ray image are ours: the authors' grid was 1 x 1 x 1.3 m; ours
    covers the S1 plant placements (a 0.5 m plant offset by up to +-0.1 m) and keeps the
    33-candidate scoring under 0.5 s on two CPU cores (``sslnbv bench``,
    ``ig_prediction_voxel_s``).
    """

    voxel_size_m: float | None = None
    """Voxel edge; None: the cycle's cloud resolution (delta of Eq. 2, the VoxelGrid edge of
    section 2.1.3: 3 mm simulated, 1 cm on RW). A finer grid than the cloud leaves the
    voxels between its points unknown however often they are seen, so a seen side scores
    like an unseen one."""
    workspace_lo_m: tuple[float, float, float] = (-0.35, -0.35, -0.02)
    """Low corner of the grid, used when the cycle gives no ``workspace_bounds_m``."""
    workspace_hi_m: tuple[float, float, float] = (0.35, 0.35, 0.70)
    """High corner of the grid, used when the cycle gives no ``workspace_bounds_m``."""
    prior: float = 0.1
    """Occupancy probability of a voxel never observed."""
    free_log_odds: float = -1.4
    """Log-odds added to every voxel a ray traverses before its endpoint."""
    hit_log_odds: float = 1.4
    """Log-odds added to the voxel of a measured point."""
    updates_per_scan: int = 4
    """Steps applied to a voxel seen in one scan (ours, see ``OccupancyGrid.integrate``)."""
    clamp_log_odds: tuple[float, float] = (-3.5, 3.5)
    """Log-odds bounds (p 0.03 .. 0.97; ours: the lower bound must lie below the prior)."""
    near_m: float = 0.05
    """Closest sample depth (along the optical axis, like the sensor's clip) of a ray."""
    far_m: float = 1.5
    """Farthest sample depth of a scoring ray; points deeper than this count as misses."""
    samples_per_ray: int = 128
    """Evenly spaced samples per scoring ray between ``near_m`` and ``far_m``."""
    gain: str = "transmittance_entropy"
    """``"transmittance_entropy"`` (authors), ``"occlusion_aware"`` or ``"unobserved"``."""
    gain_region: str = "surface"
    """Voxels whose entropy counts: ``"surface"`` (ours: near an occupied voxel, the plant
    region) or ``"grid"`` (the authors': every voxel of the workspace)."""
    surface_margin_voxels: int = 3
    """Radius of the ``"surface"`` region around occupied voxels (3 voxels = 9 mm)."""
    unknown_range: tuple[float, float] = (0.2, 0.8)
    """Probabilities counted as unknown by the ``"unobserved"`` gain (Isler et al.)."""
    ray_image_width_px: int = 96
    """Width of the subsampled image whose pixel rays score a candidate (same FOV)."""
    integrate_misses: bool = True
    """Clear space along the pixels of an observation that returned no point."""
    miss_cell_px: int = 8
    """Pixel blocks without any point count as empty (coarse, so no ray slips through),
    for a 3 mm cloud; a sparser cloud's blocks grow with its point spacing
    (:meth:`for_cloud`: 27 px for RW's 1 cm)."""
    miss_ray_stride_px: int = 2
    """Pixel spacing of the free rays cast through empty blocks (2 px ~ 3 mm at 0.6 m)."""
    backend: str = "auto"
    """``"numba"``, ``"torch"`` or ``"auto"`` (torch on a CUDA device if one exists)."""

    def __post_init__(self) -> None:
        if self.gain not in GAIN_KINDS:
            raise ValueError(f"gain must be one of {sorted(GAIN_KINDS)}, got {self.gain!r}")
        if self.gain_region not in ("surface", "grid"):
            raise ValueError(f"gain_region must be 'surface' or 'grid', got {self.gain_region!r}")
        if self.surface_margin_voxels < 0:
            raise ValueError(f"surface_margin_voxels must be >= 0, got "
                             f"{self.surface_margin_voxels}")
        if self.backend not in ("auto", "numba", "torch"):
            raise ValueError(f"backend must be auto, numba or torch, got {self.backend!r}")
        if not 0.0 < self.prior < 1.0 or (self.voxel_size_m is not None
                                          and self.voxel_size_m <= 0.0):
            raise ValueError("need 0 < prior < 1 and a positive voxel size (or None: the "
                             "cloud's resolution)")
        lo, hi = self.clamp_log_odds
        if not lo < _logit(self.prior) < hi:
            raise ValueError(f"the prior's log-odds {_logit(self.prior):.3f} must lie inside "
                             f"clamp_log_odds {self.clamp_log_odds}")
        u_lo, u_hi = self.unknown_range
        if self.gain == "unobserved" and not u_lo <= self.prior <= u_hi:
            raise ValueError(f"the 'unobserved' gain with prior {self.prior} outside "
                             f"unknown_range {self.unknown_range} ignores unseen space; "
                             "use VoxelNBVConfig.classic('unobserved') (prior 0.5)")
        if self.updates_per_scan < 1:
            raise ValueError(f"updates_per_scan must be >= 1, got {self.updates_per_scan}")
        if not 0.0 <= self.near_m < self.far_m or self.samples_per_ray < 2:
            raise ValueError("need 0 <= near_m < far_m and at least 2 samples per ray")

    @classmethod
    def classic(cls, gain: str = "occlusion_aware", **overrides: Any) -> VoxelNBVConfig:
        """Preset for the classic gains (Isler et al. 2016): prior 0.5."""
        return cls(gain=gain, prior=0.5, **overrides)

    def for_cloud(self, resolution_m: float) -> VoxelNBVConfig:
        """This config for clouds of point spacing ``resolution_m`` (a cycle's delta): the
        voxel edge where none is set, and miss blocks wide enough that no free ray slips
        between the points of a surface."""
        cell = max(1, round(self.miss_cell_px * resolution_m / MISS_CELL_CLOUD_M))
        return dataclasses.replace(self, voxel_size_m=self.voxel_size_m or resolution_m,
                                   miss_cell_px=cell)

    @property
    def sample_depths_m(self) -> np.ndarray:
        """(samples_per_ray,) depths of the samples of every scoring ray."""
        return np.linspace(self.near_m, self.far_m, self.samples_per_ray)


def _logit(p: float) -> float:
    return float(np.log(p / (1.0 - p)))


# --------------------------------------------------------------------------- the map


@dataclass
class OccupancyGrid:
    """Log-odds occupancy over an axis-aligned box; voxel ``(i, j, k)`` spans
    ``origin_m + [i, j, k] * voxel_size_m`` to one voxel further."""

    log_odds: np.ndarray
    """(nx, ny, nz) float32 log-odds."""
    origin_m: np.ndarray
    """(3,) world position of the low corner."""
    voxel_size_m: float
    """Voxel edge in metres."""
    n_scans: int = field(default=0)
    """Number of scans integrated."""

    @classmethod
    def empty(cls, lo_m: np.ndarray, hi_m: np.ndarray, voxel_size_m: float,
              prior: float) -> OccupancyGrid:
        """A grid covering ``[lo_m, hi_m]`` with every voxel at ``prior``."""
        lo, hi = np.asarray(lo_m, dtype=np.float64), np.asarray(hi_m, dtype=np.float64)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(hi <= lo):
            raise ValueError(f"workspace bounds must be two (3,) corners with lo < hi, "
                             f"got {lo.tolist()} and {hi.tolist()}")
        shape = tuple(int(n) for n in np.ceil((hi - lo) / voxel_size_m - 1e-9))
        log_odds = np.full(shape, _logit(prior), dtype=np.float32)
        return cls(log_odds, lo, float(voxel_size_m))

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.log_odds.shape  # type: ignore[return-value]

    def probabilities(self) -> np.ndarray:
        """(nx, ny, nz) occupancy probabilities (a new array)."""
        return 1.0 / (1.0 + np.exp(-self.log_odds.astype(np.float64)))

    def voxel_index(self, points_m: np.ndarray) -> np.ndarray:
        """(n, 3) int index of the voxel containing each of the (n, 3) points."""
        return np.floor((np.asarray(points_m) - self.origin_m) / self.voxel_size_m).astype(int)

    def integrate(self, camera_m: np.ndarray, endpoints_m: np.ndarray, hit: np.ndarray,
                  config: VoxelNBVConfig) -> None:
        """Add one scan in place: rays from ``camera_m`` (3,) to ``endpoints_m`` (n, 3);
        ``hit`` (n,) bool marks measured points (the others are free to their end).

        Every voxel a ray crosses is free, every hit voxel occupied; within one scan a
        voxel is updated once and occupied wins (OctoMap's rule, so grazing rays do not
        erode thin leaves). That update is ``updates_per_scan`` log-odds steps: the
        authors cast every pixel of a 960 x 540 depth image, and a 3 mm voxel at 0.6 m
        covers dozens of them, so a seen voxel saturates in one scan. Our input is the
        3 mm cloud, about one point per voxel; one +1.4 step from the 0.1 prior would
        leave a seen surface at p = 0.31, transparent to the gain's opacity.
        """
        n = config.updates_per_scan
        kernels.integrate_scan(self.log_odds, self.origin_m, self.voxel_size_m, camera_m,
                               endpoints_m, hit, n * config.free_log_odds,
                               n * config.hit_log_odds, config.clamp_log_odds)
        self.n_scans += 1


def scan_rays(points_m: np.ndarray, pose: Pose, camera: CameraIntrinsics | None,
              config: VoxelNBVConfig) -> tuple[np.ndarray, np.ndarray]:
    """The rays of one observation: its points, plus free rays for empty pixel blocks.

    Parameters
    ----------
    points_m : (n, 3) float
        Observed points in the world frame.
    pose : Pose
        Camera-to-world pose of the observation.
    camera : CameraIntrinsics or None
        The camera that took it; without it no miss rays are added.
    config : VoxelNBVConfig

    Returns
    -------
    endpoints_m : (m, 3) float
        Ray ends: the points (deeper ones cut at ``far_m``) then the miss rays' ends.
    hit : (m,) bool
        True for measured points closer than ``far_m``.
    """
    points = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    depth_m = pose.inverse_transform(points)[:, 2]
    hit = depth_m <= config.far_m
    # A return beyond the far range is not trusted as a surface, only as free space.
    scale = np.where(hit, 1.0, config.far_m / np.maximum(depth_m, 1e-9))
    endpoints = pose.position_m + (points - pose.position_m) * scale[:, None]
    if camera is None or not config.integrate_misses:
        return endpoints, hit
    misses = _miss_endpoints(points, pose, camera, config)
    return np.vstack([endpoints, misses]), np.concatenate([hit, np.zeros(len(misses), bool)])


def _miss_endpoints(points_m: np.ndarray, pose: Pose, camera: CameraIntrinsics,
                    config: VoxelNBVConfig) -> np.ndarray:
    """(k, 3) far-range ends of free rays through the pixel blocks that hold no point.

    Emptiness is judged on coarse blocks (``miss_cell_px``, grown with the cloud's point
    spacing by :meth:`VoxelNBVConfig.for_cloud`: the cloud fills every block a surface
    covers, so no miss ray slips through a leaf and clears the space behind it);
    inside empty blocks rays are cast every ``miss_ray_stride_px`` pixels, dense enough
    to clear every voxel near the plant.
    """
    cell, stride = max(1, config.miss_cell_px), max(1, config.miss_ray_stride_px)
    n_u, n_v = -(-camera.width_px // cell), -(-camera.height_px // cell)
    local = pose.inverse_transform(points_m)
    front = local[:, 2] > 1e-9
    u = local[front, 0] / local[front, 2] * camera.focal_px + 0.5 * camera.width_px
    v = local[front, 1] / local[front, 2] * camera.focal_px + 0.5 * camera.height_px
    ok = (u >= 0) & (u < camera.width_px) & (v >= 0) & (v < camera.height_px)
    occupied = np.zeros((n_v, n_u), dtype=bool)
    occupied[(v[ok] // cell).astype(int), (u[ok] // cell).astype(int)] = True
    ray_u = np.arange(0.5 * stride, camera.width_px, stride)
    ray_v = np.arange(0.5 * stride, camera.height_px, stride)
    uu, vv = np.meshgrid(ray_u, ray_v)
    empty = ~occupied[(vv // cell).astype(int), (uu // cell).astype(int)]
    rays = np.stack([(uu[empty] - 0.5 * camera.width_px) / camera.focal_px,
                     (vv[empty] - 0.5 * camera.height_px) / camera.focal_px,
                     np.ones(int(empty.sum()))], axis=1)
    return pose.transform(rays * config.far_m)


# --------------------------------------------------------------------------- scoring


def scoring_camera(camera: CameraIntrinsics, width_px: int) -> CameraIntrinsics:
    """The camera subsampled to ``width_px`` columns, same FOV and aspect ratio."""
    height_px = max(1, round(camera.height_px * width_px / camera.width_px))
    return dataclasses.replace(camera, width_px=int(width_px), height_px=int(height_px))


def candidate_rays(candidates: list[Pose], camera: CameraIntrinsics,
                   config: VoxelNBVConfig) -> tuple[np.ndarray, np.ndarray]:
    """Scoring rays of every candidate.

    Returns
    -------
    origins_m : (c, 3) float
        Camera centres.
    directions : (c, r, 3) float
        World-frame pixel directions of the subsampled image, unit depth.
    """
    small = scoring_camera(camera, config.ray_image_width_px)
    # Column-major pixel order: consecutive rays of a horizontal view then differ in z,
    # the grid's contiguous axis, and share cache lines (about 25 % faster).
    order = np.arange(small.width_px * small.height_px).reshape(small.height_px, -1).T.ravel()
    pairs = [camera_rays(small, pose) for pose in candidates]
    return np.stack([p[0] for p in pairs]), np.stack([p[1][order] for p in pairs])


def resolve_backend(
    config: VoxelNBVConfig, device: str | torch.device | None = None
) -> tuple[str, torch.device | None]:
    """(backend, torch device or None) actually used for scoring.

    ``"auto"`` takes torch on ``device`` when it is a CUDA device, torch on the first CUDA
    device when none is given and one is available, and numba otherwise.
    """
    if config.backend == "numba":
        return "numba", None
    try:
        import torch
    except ImportError as err:
        if config.backend == "torch":
            raise ImportError("the torch backend of Voxel-NBV needs torch: "
                              "pip install torch") from err
        return "numba", None
    if device is not None:
        dev = torch.device(device)
        if config.backend == "torch" or dev.type != "cpu":
            return "torch", dev
        return "numba", None
    if torch.cuda.is_available():
        return "torch", torch.device("cuda", torch.cuda.current_device())
    return ("torch", torch.device("cpu")) if config.backend == "torch" else ("numba", None)


def candidate_gains(grid: OccupancyGrid, origins_m: np.ndarray, directions: np.ndarray,
                    config: VoxelNBVConfig, backend: str = "numba",
                    device: str | torch.device | None = None) -> np.ndarray:
    """(c,) information gain in nats of each candidate (rays from :func:`candidate_rays`)."""
    region = (kernels.surface_region(grid.log_odds, config.surface_margin_voxels)
              if config.gain_region == "surface" else None)
    args = (grid.log_odds, grid.origin_m, grid.voxel_size_m, origins_m, directions,
            config.sample_depths_m, GAIN_KINDS[config.gain], *config.unknown_range, region)
    if backend == "torch":
        return kernels.torch_candidate_gains(*args, device=device or "cpu")
    if backend == "numba":
        return kernels.numba_candidate_gains(*args)
    if backend == "reference":
        return kernels.reference_candidate_gains(*args)
    raise ValueError(f"unknown backend {backend!r}")


# --------------------------------------------------------------------------- planner


@register_planner("voxel")
class VoxelNBVPlanner(Planner):
    """Voxel-NBV: integrate new observations, score every unvisited candidate, take the max.

    Parameters
    ----------
    config : VoxelNBVConfig, optional
        Defaults to the paper's values; ``overrides`` replace single fields.
    device : torch device or str, optional
        Where the torch backend runs; see :func:`resolve_backend`.
    """

    def __init__(self, config: VoxelNBVConfig | None = None,
                 device: str | torch.device | None = None, **overrides: Any) -> None:
        self.config = dataclasses.replace(config or VoxelNBVConfig(), **overrides)
        self.backend, self.device = resolve_backend(self.config, device)

    gain_label = "Voxel-NBV gain (nats)"

    def reset(self, cycle: ReconstructionCycle, rng: np.random.Generator) -> None:
        super().reset(cycle, rng)
        bounds = cycle.workspace_bounds_m
        lo, hi = bounds if bounds is not None else (self.config.workspace_lo_m,
                                                    self.config.workspace_hi_m)
        self.cycle_config = self.config.for_cloud(cycle.delta_m)
        self.grid = OccupancyGrid.empty(np.asarray(lo), np.asarray(hi),  # for_cloud set it:
                                        cast(float, self.cycle_config.voxel_size_m),
                                        self.config.prior)
        self.n_integrated = 0
        self.ray_origins_m, self.ray_directions = candidate_rays(
            list(cycle.candidates), cycle.camera, self.config)

    def integrate(self, state: CycleState) -> None:
        """Add the observations of ``state`` that are not in the map yet."""
        camera = self.cycle.camera
        for obs in state.observations[self.n_integrated:]:
            endpoints, hit = scan_rays(obs.points, obs.pose, camera, self.cycle_config)
            self.grid.integrate(obs.pose.position_m, endpoints, hit, self.cycle_config)
        self.n_integrated = len(state.observations)

    def select(self, state: CycleState) -> int:
        self.integrate(state)
        todo = unvisited(state)
        if len(todo) == 0:
            raise ValueError("every candidate has been visited")
        gains = np.full(len(self.ray_origins_m), np.nan)
        gains[todo] = candidate_gains(self.grid, self.ray_origins_m[todo],
                                      self.ray_directions[todo], self.cycle_config, self.backend,
                                      self.device)
        return self.choose(state, gains)


VARIANTS: dict[str, VoxelNBVConfig] = {
    "voxel-grid": VoxelNBVConfig(gain_region="grid", voxel_size_m=0.003),
    "voxel-occlusion": VoxelNBVConfig.classic("occlusion_aware"),
    "voxel-unobserved": VoxelNBVConfig.classic("unobserved"),
}
"""Planner names of other Voxel-NBV gains (CLI ``--planner``): ``voxel-grid`` is the
authors' gain over the whole workspace on their 3 mm grid whatever the cloud, the others
are the classic gains of Isler et al. (2016) on the same surface region as ``voxel``."""
for _name, _config in VARIANTS.items():
    register_planner(_name)(partial(VoxelNBVPlanner, _config))
