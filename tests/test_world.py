"""Scenarios, the simulated sensor and view sources."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sslnbv.geometry.pose import Pose
from sslnbv.world.scenarios import get_scenario, read_views_file
from sslnbv.world.sensor import NoiseModel, RaycastScene, add_noise, place_points
from sslnbv.world.sources import SimulatedSource


def test_s1_candidates_geometry():
    s1 = get_scenario("s1")
    cands = s1.candidates()
    assert len(cands) == 33 and s1.grid_shape == (11, 3)
    pos = np.array([c.position_m for c in cands])
    np.testing.assert_allclose(np.hypot(pos[:, 0], pos[:, 1]), 0.6)
    assert sorted(set(pos[:, 2].round(3))) == [0.04, 0.25, 0.46]
    for c in cands:  # horizontal, facing the z axis
        f = c.forward
        assert abs(f[2]) < 1e-9
        np.testing.assert_allclose(f[:2], -c.position_m[:2] / np.linalg.norm(c.position_m[:2]))
    assert cands[3 * 3 + 1].position_m[2] == pytest.approx(0.25)  # a4h2 -> index 10


def test_placements_follow_the_grids():
    rng = np.random.default_rng(0)
    s1, s2, rw = (get_scenario(n) for n in ("s1", "s2", "rw"))
    for _ in range(50):
        p = s1.sample_placement(rng)
        assert max(abs(p.offset_m[0]), abs(p.offset_m[1])) <= 0.1 + 1e-9
        assert np.isclose(p.offset_m[0] / 0.02, round(p.offset_m[0] / 0.02))
        assert p.theta_deg % 20 == 0
        assert max(abs(x) for x in s2.sample_placement(rng).offset_m[:2]) <= 0.3 + 1e-9
    assert {p.theta_deg for p in rw.placements()} == {0, 90, 180, 270}
    assert rw.placements()[0].offset_m == (0.9, 0.0, 0.65)


def test_rw_views_semicylinder():
    rw = get_scenario("rw")
    pos = np.array([c.position_m for c in rw.candidates()])
    rel = pos[:, :2] - np.array([0.9, 0.0])
    np.testing.assert_allclose(np.hypot(*rel.T), 0.45)
    ang = np.degrees(np.arctan2(rel[:, 1], -rel[:, 0]))
    assert ang.min() == pytest.approx(-60) and ang.max() == pytest.approx(60)
    assert rw.n_views == 15 and rw.delta_m == 0.01


def test_views_file_json_and_text(tmp_path):
    rows = [[0.5, 0, 0.2, 0, 0, 0, 1], [0, 0.5, 0.2, 0, 0, 0.7071, 0.7071]]
    (tmp_path / "v.json").write_text(json.dumps(rows))
    (tmp_path / "v.txt").write_text("# x y z qx qy qz qw\n" + "\n".join(
        " ".join(map(str, r)) for r in rows))
    for name in ("v.json", "v.txt"):
        poses = read_views_file(tmp_path / name)
        assert len(poses) == 2 and isinstance(poses[0], Pose)
    assert get_scenario("s1", tmp_path / "v.txt").n_candidates == 2
    (tmp_path / "bad.txt").write_text("0 0 0 0 0 0 0\n")
    with pytest.raises(ValueError, match="bad pose"):
        read_views_file(tmp_path / "bad.txt")


def test_capture_sees_the_plant_and_empty_view_is_empty(toy, small_s1):
    rng = np.random.default_rng(0)
    placement = small_s1.placements()[0]
    source = SimulatedSource(toy, small_s1, placement, rng)
    cloud = source.capture(4)
    assert len(cloud) > 100
    # every point lies on the plant: close to the placed mesh's vertices' bounding box
    verts = place_points(toy.vertices, placement.offset_m, placement.theta_deg)
    assert np.all(cloud >= verts.min(0) - 0.005) and np.all(cloud <= verts.max(0) + 0.005)
    away = Pose(np.array([0.6, 0, 0.2]), np.array([0, 0.7071068, 0, 0.7071068]))
    scene = RaycastScene(verts, toy.triangles)
    assert len(source.sensor.capture(scene, away)) == 0


def test_noise_model_perturbs_depth():
    depth = np.full((40, 40), 0.6)
    depth[:, 20:] = np.inf
    noisy = add_noise(depth, NoiseModel(), np.random.default_rng(0))
    finite = np.isfinite(noisy[:, :19])
    assert 0.9 < finite.mean() < 1.0  # dropout
    sd = np.std(noisy[:, :19][finite])
    assert 0.0005 < sd < 0.01  # axial noise of sigma(0.6 m) ~ 1.3 mm


def test_dataset_replay_equals_the_simulator(tmp_path, toy, toy_gt, small_s1):
    from sslnbv.env.cycle import ReconstructionCycle
    from sslnbv.world.dataset import collect_dataset, read_dataset_meta
    from sslnbv.world.sources import DatasetSource

    placement = small_s1.placements()[7]
    sim = SimulatedSource(toy, small_s1, placement, np.random.default_rng(0), toy_gt)
    collect_dataset(tmp_path, small_s1, {("toy", placement.label()): sim})
    assert read_dataset_meta(tmp_path)["scenario"] == "s1"
    replay = DatasetSource(tmp_path, "toy", placement.label(), small_s1)
    runs = []
    for source in (sim, replay):
        cycle = ReconstructionCycle(source, 10)
        state = cycle.reset(4)
        for v in (15, 26, 0):
            state = cycle.step(v)
        runs.append((state.ig, state.recon_ratio, len(state.accumulated)))
    assert runs[0] == runs[1]


def test_mesh_file_plants_are_stored_under_their_stem(tmp_path, toy, toy_gt, small_s1):
    from sslnbv.world.dataset import collect_dataset
    from sslnbv.world.plants import plant_label
    from sslnbv.world.sources import DatasetSource

    assert [plant_label(p) for p in ("T3", "toy", "meshes/T3.obj", "a/b/my plant.ply")] == [
        "T3", "toy", "T3", "my plant"]
    placement = small_s1.placements()[0]
    sim = SimulatedSource(toy, small_s1, placement, np.random.default_rng(0), toy_gt)
    plant = str(tmp_path / "meshes" / "leafy.obj")
    collect_dataset(tmp_path / "d", small_s1, {(plant, placement.label()): sim})
    assert (tmp_path / "d" / "leafy" / placement.label() / "view_0.ply").is_file()
    assert DatasetSource(tmp_path / "d", plant, placement.label(), small_s1).capture(0).size
    with pytest.raises(ValueError, match="share a name"):
        collect_dataset(tmp_path / "e", small_s1, {(plant, "a"): sim, ("x/leafy.stl", "a"): sim})


def test_depth_image_rays_match_camera_rays(toy, small_s1):
    import open3d as o3d

    from sslnbv.geometry.camera import camera_rays

    scene = RaycastScene(toy.vertices, toy.triangles)
    pose = small_s1.candidates()[4]
    depth = scene.depth_image(small_s1.camera, pose)
    origin, dirs = camera_rays(small_s1.camera, pose)
    rays = np.c_[np.broadcast_to(origin, dirs.shape), dirs].astype(np.float32)
    ours = scene.scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    assert np.isfinite(depth).sum() > 50
    np.testing.assert_allclose(depth.ravel(), ours, rtol=1e-5)
