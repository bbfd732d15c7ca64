"""Voxel-NBV: the gain equations on hand-made rays, the fast kernels against the numpy
reference, the map update and the planner on a fake cycle."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.geometry.pose import look_at
from sslnbv.planners.base import make_planner
from sslnbv.planners.voxel import (
    GAIN_KINDS,
    OccupancyGrid,
    VoxelNBVConfig,
    VoxelNBVPlanner,
    candidate_gains,
    candidate_rays,
    scan_rays,
)
from sslnbv.planners.voxel_kernels import _gain_blocks, surface_region

BACKENDS = ("reference", "numba", "torch")
SMALL = dict(voxel_size_m=0.01, workspace_lo_m=(-0.2, -0.2, -0.2),
             workspace_hi_m=(0.2, 0.2, 0.2), ray_image_width_px=16)


def entropy(p: float) -> float:
    return float(-(p * np.log(p) + (1 - p) * np.log(1 - p)))


def logit(p: float) -> float:
    return float(np.log(p / (1 - p)))


def gains_of(backend: str, grid: OccupancyGrid, origins, dirs, config) -> np.ndarray:
    return candidate_gains(grid, origins, dirs, config, backend,
                           "cpu" if backend == "torch" else None)


# --------------------------------------------------------------------------- equations


def one_ray_grid(probs: list[float]) -> tuple[OccupancyGrid, np.ndarray, np.ndarray]:
    """A 1-voxel-thick row of voxels along +x and one ray through their centres."""
    log_odds = np.array([logit(p) for p in probs], dtype=np.float32).reshape(-1, 1, 1)
    grid = OccupancyGrid(log_odds, np.zeros(3), 1.0)
    origins = np.array([[-0.5, 0.5, 0.5]])  # sample depths 1, 2, ... hit voxel centres
    dirs = np.array([[[1.0, 0.0, 0.0]]])
    return grid, origins, dirs


@pytest.mark.parametrize("backend", BACKENDS)
def test_transmittance_entropy_gain_matches_hand_computation(backend: str) -> None:
    grid, origins, dirs = one_ray_grid([0.1, 0.3, 0.9, 0.4])
    config = VoxelNBVConfig(near_m=1.0, far_m=4.0, samples_per_ray=4, gain_region="grid")
    # opacity is a step at p = 0.51: the 0.9 voxel is seen, the one behind it is not.
    expected = entropy(0.1) + entropy(0.3) + entropy(0.9)
    got = gains_of(backend, grid, origins, dirs, config)
    assert got == pytest.approx([expected], rel=1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_occlusion_aware_and_unobserved_gains_match_hand_computation(backend: str) -> None:
    grid, origins, dirs = one_ray_grid([0.5, 0.3, 0.9, 0.4])
    p_vis = [1.0, 0.5, 0.5 * 0.7, 0.5 * 0.7 * 0.1]
    h = [entropy(p) for p in (0.5, 0.3, 0.9, 0.4)]
    occlusion = VoxelNBVConfig.classic("occlusion_aware", near_m=1.0, far_m=4.0,
                                       samples_per_ray=4, gain_region="grid")
    unobserved = VoxelNBVConfig.classic("unobserved", near_m=1.0, far_m=4.0,
                                        samples_per_ray=4, gain_region="grid")
    got_o = gains_of(backend, grid, origins, dirs, occlusion)
    got_u = gains_of(backend, grid, origins, dirs, unobserved)
    assert got_o == pytest.approx([np.dot(p_vis, h)], rel=1e-6)
    # 0.9 is outside the unknown range [0.2, 0.8]: it occludes but adds nothing.
    assert got_u == pytest.approx([np.dot(p_vis, h) - p_vis[2] * h[2]], rel=1e-6)


def test_samples_outside_the_grid_add_nothing() -> None:
    grid, origins, dirs = one_ray_grid([0.1, 0.1])
    config = VoxelNBVConfig(near_m=1.0, far_m=8.0, samples_per_ray=8, gain_region="grid")
    for backend in BACKENDS:
        got = gains_of(backend, grid, origins, dirs, config)
        assert got == pytest.approx([2 * entropy(0.1)], rel=1e-6), backend


@pytest.mark.parametrize("backend", BACKENDS)
def test_surface_region_counts_only_voxels_near_an_occupied_one(backend: str) -> None:
    probs = [0.1, 0.1, 0.1, 0.3, 0.9, 0.4, 0.1]
    grid, origins, dirs = one_ray_grid(probs)
    config = VoxelNBVConfig(near_m=1.0, far_m=7.0, samples_per_ray=7,
                            surface_margin_voxels=1)
    # voxels 3, 4, 5 lie within one voxel of the occupied voxel 4; 5 and 6 are hidden
    got = gains_of(backend, grid, origins, dirs, config)
    assert got == pytest.approx([entropy(0.3) + entropy(0.9)], rel=1e-6)


def test_surface_region_is_a_ball_around_occupied_voxels() -> None:
    log_odds = np.full((9, 9, 9), -2.0, dtype=np.float32)
    log_odds[4, 4, 4] = 2.0
    region = surface_region(log_odds, 2)
    i, j, k = np.nonzero(region)
    assert np.all((i - 4) ** 2 + (j - 4) ** 2 + (k - 4) ** 2 <= 4)
    assert region.sum() == 33  # the lattice points of a radius-2 ball
    log_odds[0, 0, 0] = 2.0  # a corner: the ball is cut by the grid, not wrapped
    assert surface_region(log_odds, 1).sum() == 7 + 4
    assert not surface_region(np.full((3, 3, 3), -1.0, np.float32), 3).any()


# --------------------------------------------------------------------------- fast == slow


def random_scene(rng: np.random.Generator, n_views: int = 6):
    config = VoxelNBVConfig(**SMALL, near_m=0.05, far_m=0.8, samples_per_ray=48)
    grid = OccupancyGrid.empty(np.array(SMALL["workspace_lo_m"]),
                               np.array(SMALL["workspace_hi_m"]), 0.01, config.prior)
    # lattice values of real maps, plus continuous ones, plus a few occupied voxels
    lattice = np.array([-3.5, logit(0.1), -2.1, -0.797, -0.7, 0.603, 2.003, 3.5])
    values = rng.choice(lattice, size=grid.shape)
    mixed = rng.random(grid.shape) < 0.3
    values[mixed] = rng.uniform(-3.5, 3.5, size=mixed.sum())
    grid.log_odds[...] = np.where(rng.random(grid.shape) < 0.6, logit(0.1), values)
    angles = rng.uniform(0, 2 * np.pi, n_views)
    poses = [look_at(np.array([0.45 * np.cos(a), 0.45 * np.sin(a), rng.uniform(-0.1, 0.1)]),
                     rng.uniform(-0.05, 0.05, 3)) for a in angles]
    camera = CameraIntrinsics(width_px=64, height_px=48, hfov_deg=60.0)
    origins, dirs = candidate_rays(poses, camera, config)
    return grid, origins, dirs, config


@pytest.mark.parametrize("region", ["grid", "surface"])
@pytest.mark.parametrize("gain", sorted(GAIN_KINDS))
def test_numba_and_torch_agree_with_reference(gain: str, region: str) -> None:
    rng = np.random.default_rng(7)
    grid, origins, dirs, config = random_scene(rng)
    config = (VoxelNBVConfig.classic(gain, **SMALL, near_m=0.05, far_m=0.8,
                                     samples_per_ray=48)
              if gain != "transmittance_entropy" else config)
    config = dataclasses.replace(config, gain_region=region, surface_margin_voxels=1)
    expected = gains_of("reference", grid, origins, dirs, config)
    assert np.all(expected > 0) and np.ptp(expected) > 1e-3 * expected.max()
    for backend in ("numba", "torch"):
        got = gains_of(backend, grid, origins, dirs, config)
        np.testing.assert_allclose(got, expected, rtol=1e-7, err_msg=backend)
        assert np.argmax(got) == np.argmax(expected), backend


def test_empty_space_skipping_keeps_the_reference_gains() -> None:
    """On a real, mostly empty map (one plane observed) the numba kernel skips the
    4^3-voxel blocks that hold no counted or opaque voxel, and its gains stay the
    reference's."""
    config = VoxelNBVConfig(**SMALL)  # the authors' gain on the surface region
    grid = observed_plane_grid(config)
    region = surface_region(grid.log_odds, config.surface_margin_voxels)
    assert _gain_blocks(grid.log_odds, region).mean() < 0.2  # most samples are skipped
    poses = [look_at(np.array([0.45 * np.cos(a), 0.45 * np.sin(a), 0.02]), np.zeros(3))
             for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)]
    camera = CameraIntrinsics(width_px=64, height_px=48, hfov_deg=60.0)
    origins, dirs = candidate_rays(poses, camera, config)
    expected = gains_of("reference", grid, origins, dirs, config)
    assert np.ptp(expected) > 0.1 * expected.max()  # views differ: the test can tell
    np.testing.assert_allclose(gains_of("numba", grid, origins, dirs, config), expected,
                               rtol=1e-9)


# --------------------------------------------------------------------------- the map


def plane_cloud(x_m: float = 0.055, half_m: float = 0.08, step_m: float = 0.004) -> np.ndarray:
    """(n, 3) points of the square x = x_m, |y|, |z| <= half_m."""
    s = np.arange(-half_m, half_m + 1e-9, step_m)
    yy, zz = np.meshgrid(s, s)
    return np.stack([np.full(yy.size, x_m), yy.ravel(), zz.ravel()], axis=1)


def observed_plane_grid(config: VoxelNBVConfig, camera=None) -> OccupancyGrid:
    grid = OccupancyGrid.empty(np.array(config.workspace_lo_m),
                               np.array(config.workspace_hi_m), config.voxel_size_m,
                               config.prior)
    pose = look_at(np.array([-0.4, 0.0, 0.0]), np.zeros(3))
    endpoints, hit = scan_rays(plane_cloud(), pose, camera, config)
    grid.integrate(pose.position_m, endpoints, hit, config)
    return grid


def test_map_marks_surface_occupied_and_space_before_it_free() -> None:
    config = VoxelNBVConfig(**SMALL)
    grid = observed_plane_grid(config)
    p = grid.probabilities()
    i_plane, j, k = grid.voxel_index(np.array([[0.055, 0.0, 0.0]]))[0]
    occupied = 1 / (1 + np.exp(-(logit(0.1) + config.updates_per_scan * 1.4)))
    assert p[i_plane, j, k] == pytest.approx(occupied, rel=1e-5)
    assert occupied > 0.9
    assert np.all(p[:i_plane, j, k] == pytest.approx(1 / (1 + np.exp(3.5)), rel=1e-5))
    assert np.all(p[i_plane + 1:, j, k] == pytest.approx(0.1, rel=1e-5))  # behind: unseen
    # every plane voxel stays occupied although grazing rays of the same scan cross them
    span = grid.voxel_index(np.array([[0.055, -0.075, -0.075], [0.055, 0.075, 0.075]]))
    assert p[i_plane, span[0, 1]:span[1, 1] + 1, span[0, 2]:span[1, 2] + 1].min() > 0.9


def test_misses_clear_the_empty_pixels_and_far_points_are_not_surfaces() -> None:
    config = VoxelNBVConfig(**SMALL)
    camera = CameraIntrinsics(width_px=64, height_px=48, hfov_deg=60.0)
    pose = look_at(np.array([-0.4, 0.0, 0.0]), np.zeros(3))
    far_point = pose.transform(np.array([[0.0, 0.0, 2.0]]))
    endpoints, hit = scan_rays(far_point, pose, camera, config)
    assert not hit.any() and len(endpoints) == 1 + 32 * 24 - 16  # its 8 x 8 block: no misses
    assert np.linalg.norm(endpoints[0] - pose.position_m) == pytest.approx(config.far_m)
    grid = observed_plane_grid(config, camera)
    p = grid.probabilities()
    # beside the plane (in view, no point there) the space is cleared, beside it unseen
    beside = grid.voxel_index(np.array([[0.0, 0.15, 0.0], [0.0, 0.0, 0.15]]))
    assert np.all(p[tuple(beside.T)] < 0.05)
    no_miss = observed_plane_grid(config).probabilities()
    assert np.all(no_miss[tuple(beside.T)] == pytest.approx(0.1, rel=1e-5))


# --------------------------------------------------------------------------- planner


def fake_cycle(config: VoxelNBVConfig, spacing_m: float = 0.004):
    camera = CameraIntrinsics(width_px=64, height_px=48, hfov_deg=60.0)
    front = look_at(np.array([-0.4, 0.0, 0.0]), np.zeros(3))  # the observed side
    back = look_at(np.array([0.4, 0.0, 0.0]), np.zeros(3))  # faces unseen space
    side = look_at(np.array([0.0, -0.4, 0.0]), np.zeros(3))
    cycle = SimpleNamespace(candidates=[front, side, back], camera=camera, delta_m=spacing_m,
                            workspace_bounds_m=(np.array(config.workspace_lo_m),
                                                np.array(config.workspace_hi_m)))
    obs = SimpleNamespace(view=0, pose=front, points=plane_cloud(step_m=spacing_m))
    state = SimpleNamespace(observations=[obs], visited=np.array([True, False, False]))
    return cycle, state


@pytest.mark.parametrize("backend", ("numba", "torch"))
def test_unseen_side_scores_higher_than_the_observed_one(backend: str) -> None:
    planner = VoxelNBVPlanner(backend=backend, device="cpu", **SMALL)
    cycle, state = fake_cycle(planner.config)
    planner.reset(cycle, np.random.default_rng(0))
    state.visited[:] = False  # let the observed view compete too
    choice = planner.select(state)
    gains = planner.last_gains
    assert gains[2] > gains[0] and choice != 0
    assert planner.n_integrated == 1 and planner.grid.n_scans == 1


@pytest.mark.parametrize("spacing_m", (0.004, 0.01))
def test_the_grid_follows_the_clouds_resolution(spacing_m: float) -> None:
    """No voxel size given: the grid's edge is the cycle's cloud resolution delta, and a
    cloud as sparse as RW's (1 cm) still marks the side it saw as known."""
    planner = VoxelNBVPlanner(backend="numba", **{k: v for k, v in SMALL.items()
                                                  if k != "voxel_size_m"})
    cycle, state = fake_cycle(planner.config, spacing_m)
    planner.reset(cycle, np.random.default_rng(0))
    state.visited[:] = False
    assert planner.select(state) != 0 and planner.grid.voxel_size_m == spacing_m
    assert planner.last_gains[2] > planner.last_gains[0]


def test_planner_is_registered_skips_visited_and_integrates_once() -> None:
    planner = make_planner("voxel", **SMALL)
    assert isinstance(planner, VoxelNBVPlanner) and planner.name == "voxel"
    cycle, state = fake_cycle(planner.config)
    planner.reset(cycle, np.random.default_rng(0))
    first = planner.select(state)
    assert first in (1, 2) and np.isnan(planner.last_gains[0])
    assert planner.select(state) == first and planner.grid.n_scans == 1
    state.visited[first] = True
    assert planner.select(state) == 3 - first
    planner.reset(cycle, np.random.default_rng(0))  # a new cycle starts from an empty map
    assert planner.grid.n_scans == 0 and planner.n_integrated == 0


def test_variants_are_registered_with_their_gains() -> None:
    grid = make_planner("voxel-grid", **SMALL)
    unobserved = make_planner("voxel-unobserved", **SMALL)
    assert grid.config.gain_region == "grid" and grid.name == "voxel-grid"
    assert (unobserved.config.gain, unobserved.config.prior) == ("unobserved", 0.5)
    cycle, state = fake_cycle(grid.config)
    for planner in (grid, unobserved, make_planner("voxel-occlusion", **SMALL)):
        planner.reset(cycle, np.random.default_rng(0))
        assert planner.select(state) in (1, 2)


def test_config_rejects_inconsistent_values() -> None:
    with pytest.raises(ValueError, match="unobserved"):
        VoxelNBVConfig(gain="unobserved")  # prior 0.1 is not "unknown": unseen space = 0
    with pytest.raises(ValueError, match="gain"):
        VoxelNBVConfig(gain="entropy")
    with pytest.raises(ValueError, match="clamp"):
        VoxelNBVConfig(clamp_log_odds=(-1.0, 3.5))
    with pytest.raises(ValueError, match="gain_region"):
        VoxelNBVConfig(gain_region="plant")
    with pytest.raises(ValueError, match="updates_per_scan"):
        VoxelNBVConfig(updates_per_scan=0)
    with pytest.raises(ValueError, match="positive voxel size"):
        VoxelNBVConfig(voxel_size_m=0.0)
    with pytest.raises(TypeError):
        VoxelNBVPlanner(voxel_size=0.01)
    assert VoxelNBVConfig.classic("unobserved").prior == 0.5
