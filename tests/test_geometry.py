"""Exact checks of Eq. (2), fusion, IG and R on hand-made clouds; poses and cameras."""

from __future__ import annotations

import numpy as np
import pytest

from sslnbv.geometry.camera import CameraIntrinsics, camera_rays
from sslnbv.geometry.cloud import (
    as_cloud,
    query_workers,
    range_filter,
    read_ply,
    statistical_outlier_removal,
    voxel_downsample,
    write_ply,
)
from sslnbv.geometry.metrics import (
    fuse,
    information_gain,
    intersection_mask,
    new_points,
    reconstruction_ratio,
)
from sslnbv.geometry.pose import Pose, look_at

DELTA = 0.003


def line(n: int, x0: float = 0.0, step: float = 0.01) -> np.ndarray:
    return np.c_[x0 + step * np.arange(n), np.zeros(n), np.zeros(n)]


def test_intersection_uses_threshold_inclusively():
    acc = np.array([[0.0, 0.0, 0.0]])
    view = np.array([[0.003, 0, 0], [0.0031, 0, 0], [0, 0.002, 0.002], [0.1, 0, 0]])
    # distances 0.003 (on the threshold), 0.0031, 0.00283, 0.1
    assert intersection_mask(view, acc, DELTA).tolist() == [True, False, True, False]


def test_new_points_and_ig_known_answer():
    acc = line(10)  # x = 0.00 .. 0.09
    view = line(8, x0=0.06)  # x = 0.06 .. 0.13: 4 old, 4 new
    assert len(new_points(view, acc, DELTA)) == 4
    assert information_gain(view, acc, DELTA) == pytest.approx(0.5)


def test_ig_of_empty_view_is_zero_and_of_first_view_is_one():
    assert information_gain(np.zeros((0, 3)), line(5), DELTA) == 0.0
    assert information_gain(line(5), np.zeros((0, 3)), DELTA) == 1.0


def test_fusion_adds_only_new_points():
    acc, view = line(10), line(8, x0=0.06)
    fused = fuse(acc, view, DELTA)
    assert len(fused) == 14
    assert information_gain(view, fused, DELTA) == 0.0


def test_reconstruction_ratio_known_answer():
    gt = line(20)
    acc = line(5) + np.array([0.0, 0.002, 0.0])  # 5 GT points within 2 mm
    assert reconstruction_ratio(gt, acc, DELTA) == pytest.approx(0.25)
    with pytest.raises(ValueError, match="ground-truth"):
        reconstruction_ratio(np.zeros((0, 3)), acc, DELTA)


def test_nan_and_inf_points_are_dropped():
    p = np.array([[0, 0, 0], [np.nan, 0, 0], [0, np.inf, 0], [1, 1, 1.0]])
    assert len(as_cloud(p)) == 2
    with pytest.raises(ValueError, match="n, 3"):
        as_cloud(np.zeros((4, 2)))


def test_voxel_downsample_means_per_voxel():
    p = np.array([[0.0001, 0, 0], [0.0009, 0, 0], [0.0051, 0, 0]])
    out = voxel_downsample(p, 0.003)
    assert sorted(out[:, 0].round(6).tolist()) == [0.0005, 0.0051]


def test_range_filter_and_sor():
    p = np.r_[line(50), [[5.0, 5.0, 5.0]]]
    assert len(range_filter(p, np.zeros(3), 0.0, 1.0)) == 50
    assert len(statistical_outlier_removal(p, 5, 1.0)) == 50


def test_ply_round_trip(tmp_path):
    p = np.random.default_rng(0).random((100, 3))
    write_ply(tmp_path / "c.ply", p)
    np.testing.assert_allclose(read_ply(tmp_path / "c.ply"), p, atol=1e-6)
    write_ply(tmp_path / "empty.ply", np.zeros((0, 3)))
    assert read_ply(tmp_path / "empty.ply").shape == (0, 3)


def test_pose_round_trip_and_look_at():
    pose = look_at(np.array([0.6, 0, 0.25]), np.array([0, 0, 0.25]))
    np.testing.assert_allclose(pose.forward, [-1, 0, 0], atol=1e-12)
    again = Pose.from_matrix(pose.matrix)
    np.testing.assert_allclose(again.matrix, pose.matrix, atol=1e-12)
    pts = np.random.default_rng(1).random((5, 3))
    np.testing.assert_allclose(pose.inverse_transform(pose.transform(pts)), pts, atol=1e-12)
    with pytest.raises(ValueError, match="quaternion"):
        Pose(np.zeros(3), np.zeros(4))


def test_camera_rays_point_forward_and_fov():
    cam = CameraIntrinsics()
    assert cam.vfov_deg == pytest.approx(55.4, abs=0.2)
    pose = look_at(np.array([1.0, 0, 0]), np.zeros(3))
    origin, dirs = camera_rays(cam, pose)
    centre = dirs[(cam.height_px // 2) * cam.width_px + cam.width_px // 2]
    assert centre[0] < 0 and abs(centre[1]) < 0.01
    half = np.degrees(np.arctan(np.abs(dirs[:, 1]).max() / 1.0))
    assert half == pytest.approx(35.0, abs=0.2)


@pytest.mark.parametrize(("value", "workers"), [("1", 1), ("3", 3), ("0", 1), ("", -1),
                                                ("2,1", -1), (None, -1)])
def test_query_workers_follow_omp_num_threads(monkeypatch, value, workers):
    """A pool worker (OMP_NUM_THREADS=1) queries on one thread; unset means every core."""
    if value is None:
        monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    else:
        monkeypatch.setenv("OMP_NUM_THREADS", value)
    assert query_workers() == workers
