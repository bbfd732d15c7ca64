"""Symmetry augmentation: S1's candidates map onto themselves under a turn about their
axis, RW's do not, and a turned sample is what the robot would measure itself."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sslnbv.env.cycle import ReconstructionCycle
from sslnbv.learning.augment import candidate_symmetry, rotate_batch
from sslnbv.learning.buffer import ReplayBatch
from sslnbv.learning.config import ssl_config
from sslnbv.learning.online import train_sslnbv
from sslnbv.world.scenarios import Placement, get_scenario
from sslnbv.world.sources import SimulatedSource
from test_learning_fakes import FakeCycle


def test_s1_has_eleven_rotations_and_rw_none():
    sym = candidate_symmetry(get_scenario("s1").candidates())
    assert sym is not None and len(sym.angles_rad) == 11
    assert sym.source[0].tolist() == list(range(33))
    assert sym.source[1][3] == 0  # one step moves a1h1 (index 0) onto a2h1 (index 3)
    assert candidate_symmetry(get_scenario("rw").candidates()) is None


def test_s1_is_its_own_mirror_image_and_a_chiral_set_is_not():
    """S1's mirror fixes the plane's own views (a1, the first angle) and swaps angle
    a1 + k with a1 - k; applied twice it is the identity, on views and points alike.
    Cameras all yawed the same way keep the turns but lose the mirror."""
    from scipy.spatial.transform import Rotation

    from sslnbv.geometry.pose import Pose
    from sslnbv.learning.augment import turn_points

    cands = get_scenario("s1").candidates()
    sym = candidate_symmetry(cands)
    assert sym.mirror_source is not None
    assert sym.mirror_source[:3].tolist() == [0, 1, 2]  # a1h1..a1h3 lie in the plane
    assert sym.mirror_source[3:6].tolist() == [30, 31, 32]  # a2 <-> a11
    assert sym.mirror_source[sym.mirror_source].tolist() == list(range(33))
    points = np.random.default_rng(0).normal(size=(20, 3))
    twice = turn_points(turn_points(points, sym, 0, mirrored=True), sym, 0, mirrored=True)
    np.testing.assert_allclose(twice, points, atol=1e-12)
    # mirror then turn: candidate j of that world is transform_source's candidate
    pos = np.array([c.position_m for c in cands])
    moved = turn_points(pos, sym, 3, mirrored=True)
    np.testing.assert_allclose(moved[sym.transform_source(3, mirrored=True)], pos, atol=1e-6)
    yaw = Rotation.from_euler("z", 10, degrees=True)
    chiral = tuple(Pose(c.position_m, (yaw * Rotation.from_quat(c.quaternion_xyzw)).as_quat())
                   for c in cands)
    sym = candidate_symmetry(chiral)
    assert sym is not None and sym.mirror is None and sym.mirror_source is None
    with pytest.raises(ValueError, match="not its own mirror image"):
        sym.transform_source(1, mirrored=True)


def test_a_turned_sample_is_what_the_turned_world_gives(toy, toy_gt, small_s1):
    """Plant turned by one angle step about the axis: the view that now faces what view
    0 faced sees the same new points (turned), so the label carries over exactly."""
    sym = candidate_symmetry(small_s1.candidates())
    step = float(np.degrees(sym.angles_rad[1]))
    moved = sym.source[1]  # candidate j of the turned world faces what moved[j] faced

    def turned(view: int) -> int:
        return int(np.flatnonzero(moved == view)[0])

    cycles = []
    for theta, start in ((0.0, 0), (step, turned(0))):
        src = SimulatedSource(toy, small_s1, Placement((0.0, 0.0, 0.0), theta),
                              np.random.default_rng(0), toy_gt)
        cycles.append(ReconstructionCycle(src, 10, "count"))
        cycles[-1].reset(start)
    for j in (4, 7, 11):
        a, b = cycles[0].candidate_label(j), cycles[1].candidate_label(turned(j))
        assert a == pytest.approx(b, rel=0.02)  # the same new surface, to voxelisation
        assert a != pytest.approx(cycles[1].candidate_label(j), rel=0.1)  # not unturned


def test_rotate_batch_moves_points_and_views_together():
    sym = candidate_symmetry(get_scenario("s1").candidates())
    pts = torch.tensor([[[0.1, 0.0, 0.2], [0.0, 0.1, 0.3]]], dtype=torch.float32)
    onehot = torch.zeros(1, 33)
    onehot[0, 0] = 1.0
    batch = ReplayBatch(pts, onehot.clone(), 0.5 * onehot, onehot.clone())
    seen = set()
    for seed in range(40):
        out = rotate_batch(batch, sym, np.random.default_rng(seed))
        k = int(out.mask[0].argmax()) // 3
        seen.add(k)
        angle = sym.angles_rad[k]
        x, y = 0.1 * np.cos(angle), 0.1 * np.sin(angle)
        np.testing.assert_allclose(out.points[0, 0].numpy(), [x, y, 0.2], atol=1e-6)
        assert out.target[0].sum() == pytest.approx(0.5) and out.view_state[0, 3 * k] == 1
    assert len(seen) > 5


def test_augmented_training_refuses_a_set_without_symmetry(tmp_path):
    with pytest.raises(ValueError, match="full cylinder"):
        train_sslnbv(ssl_config("tiny", iterations=2, augment_symmetry=True), FakeCycle,
                     tmp_path, 0)
