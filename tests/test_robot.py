"""The sensor protocol: a user's driver module (tests/fake_robot.py, a scripted robot with
pose noise and dropped frames) loaded by --sensor, and the simulator as one driver."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fake_robot import FakeRobot
from sslnbv.env.cycle import ReconstructionCycle
from sslnbv.env.factory import CycleFactory
from sslnbv.world.robot import Sensor, SensorSource, load_sensor, merge_views
from sslnbv.world.scenarios import get_scenario
from sslnbv.world.sensor import DepthFrame, RaycastScene, SimulatedCamera
from sslnbv.world.sources import SimulatedSource
from test_cli import invoke, json_of

FAKE = "fake_robot:make_robot"
FAKE_FILE = str(Path(__file__).with_name("fake_robot.py")) + ":make_robot"


def test_the_simulator_is_a_sensor_and_gives_the_camera_capture(toy, small_s1):
    placement = small_s1.placements()[3]
    source = SimulatedSource(toy, small_s1, placement, np.random.default_rng(0))
    assert isinstance(source.driver, SimulatedCamera) and isinstance(source.driver, Sensor)
    direct = source.sensor.capture(source.scene, source.candidates[5])
    np.testing.assert_array_equal(source.capture(5), direct.astype(np.float32))


def test_a_k_matrix_frame_back_projects_like_the_camera(toy, small_s1):
    cam = small_s1.camera
    pose = small_s1.candidates()[4]
    scene = RaycastScene(toy.vertices, toy.triangles)
    depth = scene.depth_image(cam, pose)
    f = cam.focal_px
    k = np.array([[f, 0, cam.width_px / 2 - 0.5], [0, f, cam.height_px / 2 - 0.5], [0, 0, 1]])
    ours, ros = DepthFrame(depth, cam, pose).points(), DepthFrame(depth, k, pose).points()
    assert len(ours) > 100 and ours.shape == ros.shape
    np.testing.assert_allclose(ours, ros, atol=1e-9)
    with pytest.raises(ValueError, match="pixels"):
        DepthFrame(depth[:10], cam, pose).points()


def test_a_driver_view_is_captured_once_and_dropped_frames_are_empty(small_s1):
    robot = FakeRobot(small_s1)
    source = SensorSource(robot, small_s1)
    clouds = [source.capture(v) for v in range(7)]
    assert robot.moves == 7 and robot.dropped == 2  # capture 5 returned None, 7 timed out
    assert len(clouds[4]) == 0 and len(clouds[6]) == 0
    assert all(len(c) > 50 for i, c in enumerate(clouds) if i not in (4, 6))
    assert source.capture(0) is clouds[0] and robot.moves == 7
    assert source.grid_shape == (11, 3) and source.ground_truth() is not None


def test_a_frame_is_placed_at_the_pose_the_robot_reports(small_s1):
    from scipy.spatial import cKDTree

    robot = FakeRobot(small_s1, position_noise_m=0.03)
    commanded = small_s1.candidates()[1]
    cloud = SensorSource(robot, small_s1).capture(1)
    frame = robot.capture()  # a second frame at the same reached pose
    on_plant = cKDTree(robot.ground_truth())
    assert np.median(on_plant.query(cloud)[0]) < 0.003
    misplaced = replace(frame, pose=commanded).points()
    assert np.median(on_plant.query(misplaced)[0]) > 0.01


def test_a_python_factory_takes_a_driver_object(small_s1):
    factory = CycleFactory(small_s1, ("toy",), sensor=FakeRobot(small_s1))
    cycle = factory(np.random.default_rng(0))
    state = cycle.reset(0)
    for v in (11, 22, 5):
        state = cycle.step(v)
    assert np.all(np.diff(state.recon_ratio) >= 0) and state.recon_ratio[-1] > 0.2


def test_without_ground_truth_r_is_not_measured_and_evaluation_says_why(tmp_path):
    class Blind(FakeRobot):
        ground_truth = None  # type: ignore[assignment]

    s1 = get_scenario("s1")
    cycle = ReconstructionCycle(SensorSource(Blind(s1), s1), 3)
    assert cycle.reset(0).recon_ratio == []
    code, out = invoke("evaluate", "--planner", "random", "--plants", "toy", "--reps", "1",
                       "--sensor", "test_robot:blind_robot", "--out", tmp_path / "e")
    assert code == 2 and "ground truth" in out and "Traceback" not in out


def blind_robot(scenario):
    """A driver without ground_truth() (used above through --sensor)."""
    robot = FakeRobot(scenario)
    robot.ground_truth = None  # type: ignore[assignment, method-assign]
    return robot


@pytest.mark.parametrize("spec, message", [
    ("fake_robot", "module:factory"),
    ("no_such_robot_module:make", "cannot import"),
    ("fake_robot:nope", "no function 'nope'"),
    ("fake_robot:ROTATION_NOISE", "no function"),
    ("test_robot:not_a_driver", "lacks move_to"),
    ("/nonexistent/robot.py:make", "no such file"),
])
def test_bad_sensor_specs_fail_clearly(spec, message):
    code, out = invoke("scan", "--plant", "toy", "--views", "0", "--sensor", spec)
    assert code == 2 and message in out and "Traceback" not in out


def not_a_driver(scenario):
    return object()


def test_scan_drives_the_robot_module_by_file_path():
    code, out = invoke("scan", "--plant", "toy", "--views", "0,11,22", "--sensor", FAKE_FILE,
                       "--json")
    assert code == 0, out
    result = json_of(out)
    assert len(result["ig"]) == 3 and result["recon_ratio"][-1] > result["recon_ratio"][0]
    assert load_sensor(FAKE_FILE, get_scenario("s1")).moves == 0


def test_evaluate_and_train_run_on_the_plugged_in_robot(tmp_path):
    code, out = invoke("evaluate", "--planner", "predefined", "--plants", "toy", "--reps", "2",
                       "--sensor", FAKE, "--workers", "2", "--out", tmp_path / "e", "--json")
    assert code == 0, out
    summary = json_of(out)
    assert summary["views"] == 10 and 0.3 < summary["final_recon_ratio"] <= 1.0
    run = tmp_path / "run"
    code, out = invoke("train", "--preset", "tiny", "--plants", "toy", "--sensor", FAKE,
                       "--out", run, "--json")
    assert code == 0, out
    assert json_of(out)["annotations"] == 24 and (run / "checkpoint.pt").is_file()


def test_merged_ground_truth_is_filtered_once_more():
    rw = get_scenario("rw")
    rng = np.random.default_rng(0)
    surface = rng.uniform(0, 0.3, (3000, 3)) * [1, 1, 0.01] + [0.8, 0, 0.9]
    outlier = np.array([[2.0, 2.0, 2.0]])  # beyond any range filter of a single view
    merged = merge_views([surface, outlier], rw.processing)
    assert np.all(merged < 1.5)  # SOR removed it; no range filter without a camera
    assert len(merged) < len(surface) / 2  # VoxelGrid 1 cm
