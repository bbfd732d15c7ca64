"""sslnbv over real ROS 1: the message conversions through rospy's own serialisation, the
transport cost, a cycle planned by the planner node over the simulated robot node (two
processes and a master) against the same cycle in-process, and a bag recorded with the
real ``rosbag record`` through ``import-bag`` and ``evaluate --dataset``.

These tests need ROS 1 (``make setup`` installs it as root on Debian/Ubuntu). Where it
is missing they fail, so that CI cannot pass without them; ``SSLNBV_SKIP_ROS=1`` skips
them deliberately on a machine without ROS.
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from sslnbv.env.cycle import ReconstructionCycle
from sslnbv.env.factory import load_plant_model
from sslnbv.evaluation.crossval import evaluate_planner
from sslnbv.geometry.pose import Pose, look_at
from sslnbv.ros.runtime import private_master, ros_available, ros_env
from sslnbv.world.scenarios import Placement, get_scenario
from sslnbv.world.sensor import DepthFrame
from sslnbv.world.sources import SimulatedSource

pytestmark = pytest.mark.slow  # starts Ray / ROS, trains or runs a study: make check skips it

SRC = Path(__file__).resolve().parents[1] / "src"
WIDTH, HEIGHT = 160, 120
SIM_QUIET = ["--width", str(WIDTH), "--height", str(HEIGHT), "--motion-time", "0",
             "--position-noise", "0", "--rotation-noise", "0"]
"""A small camera and an arm without motion time or pose noise: the in-process cycle."""


def rw_small():
    rw = get_scenario("rw")
    return replace(rw, camera=replace(rw.camera, width_px=WIDTH, height_px=HEIGHT))


@pytest.fixture(scope="session")
def ros():
    ok, why = ros_available()
    if not ok:
        if os.environ.get("SSLNBV_SKIP_ROS") == "1":
            pytest.skip(f"SSLNBV_SKIP_ROS=1: {why}")
        pytest.fail(f"ROS 1 is missing, so the ROS tests cannot run: {why} "
                    "(SSLNBV_SKIP_ROS=1 skips them)")
    from sslnbv.ros.runtime import import_rospy

    return import_rospy()


@pytest.fixture
def rosmaster(ros, tmp_path):
    """A private master on a free loopback port."""
    with private_master(tmp_path) as m:
        yield m


@pytest.fixture
def master(rosmaster, tmp_path):
    """The environment of the nodes of :func:`rosmaster`."""
    return dict(ros_env(rosmaster.uri), ROS_HOME=str(tmp_path),
                PYTHONPATH=os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]))


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def wait_for_subscribers(uri: str, topics: tuple[str, ...], proc: subprocess.Popen,
                         timeout_s: float = 120.0) -> None:
    """Until the master lists a subscriber to each topic: a loaded machine can take longer
    to start ``rosbag record`` than a tour takes to end."""
    import xmlrpc.client

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        _, _, (_, subscriptions, _) = xmlrpc.client.ServerProxy(uri).getSystemState("/test")
        subscribed = {topic for topic, nodes in subscriptions if nodes}
        if set(topics) <= subscribed:
            return
        time.sleep(0.1)
    raise AssertionError(f"nothing subscribed to {topics} within {timeout_s} s "
                         f"(recorder {'ended' if proc.poll() is not None else 'running'})")


class Nodes:
    """The node processes of one test, stopped at its end."""

    def __init__(self, env: dict, log_dir: Path) -> None:
        self.env, self.log_dir, self.procs = env, log_dir, []

    def start(self, name: str, *args: str, program: tuple[str, ...] | None = None
              ) -> subprocess.Popen:
        cmd = list(program or (sys.executable, "-m", "sslnbv")) + list(args)
        log = open(self.log_dir / f"{name}.log", "w")  # noqa: SIM115 - closed with the process
        # SIGINT as a terminal gives it: a test run in the background inherits it ignored,
        # and `rosbag record` then dies in its own handler instead of closing the bag
        proc = subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                preexec_fn=_default_sigint)
        self.procs.append((proc, log))
        return proc

    def run(self, name: str, *args: str, timeout_s: float = 180) -> str:
        proc = self.start(name, *args)
        try:
            rc = proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise AssertionError(f"{name} ran past {timeout_s} s:\n{self.log(name)}") from None
        assert rc == 0, f"{name} ended with {rc}:\n{self.log(name)}"
        return self.log(name)

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text()

    def stop(self) -> None:
        for proc, log in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            log.close()


@pytest.fixture
def nodes(master, tmp_path):
    n = Nodes(master, tmp_path)
    yield n
    n.stop()


def records(out: Path) -> list[dict]:
    lines = (out / "records.jsonl").read_text().splitlines()
    return [json.loads(line) for line in lines[1:]]


def wire(msg):
    """``msg`` through rospy's serialisation and back, as it travels."""
    buf = io.BytesIO()
    msg.serialize(buf)
    back = type(msg)()
    back.deserialize(buf.getvalue())
    return back


# -- conversions ----------------------------------------------------------------------------
def test_cloud_round_trip_is_exact(ros):
    from sensor_msgs.msg import PointCloud2, PointField

    from sslnbv.ros.convert import cloud_points, fill_cloud, fill_stamp, stamp_ns

    pts = np.random.default_rng(1).normal(size=(1000, 3)).astype(np.float32)
    msg = fill_cloud(PointCloud2(), PointField, pts, "camera_depth_optical_frame")
    fill_stamp(msg.header.stamp, 1_700_000_000_123_456_789)
    back = wire(msg)
    assert back.header.frame_id == "camera_depth_optical_frame"
    assert stamp_ns(back.header) == 1_700_000_000_123_456_789
    assert (back.width, back.height, back.point_step) == (1000, 1, 12)
    np.testing.assert_array_equal(cloud_points(back), pts.astype(np.float64))


def test_transform_and_pose_round_trip(ros):
    from geometry_msgs.msg import PoseStamped, TransformStamped

    from sslnbv.ros.convert import fill_pose, fill_transform, msg_pose, stamp_ns, transform_pose

    pose = look_at(np.array([0.45, 0.2, 1.0]), np.array([0.9, 0.0, 0.9]))
    t = wire(fill_transform(TransformStamped(), pose, "base_link", "tool0", 42))
    assert (t.header.frame_id, t.child_frame_id, stamp_ns(t.header)) == ("base_link", "tool0", 42)
    back = transform_pose(t.transform)
    np.testing.assert_array_equal(back.position_m, pose.position_m)
    np.testing.assert_allclose(back.quaternion_xyzw, pose.quaternion_xyzw, rtol=0, atol=1e-15)
    goal = wire(fill_pose(PoseStamped().pose, pose))
    np.testing.assert_array_equal(msg_pose(goal).position_m, pose.position_m)


def test_depth_image_and_camera_info_give_the_cloud(ros):
    from sensor_msgs.msg import CameraInfo, Image

    from sslnbv.ros.convert import depth_frame

    k = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    depth_mm = np.random.default_rng(2).integers(0, 1500, (48, 64)).astype("<u2")
    image = Image(height=48, width=64, encoding="16UC1", is_bigendian=0, step=128,
                  data=depth_mm.tobytes())
    info = CameraInfo(height=48, width=64, K=list(k.ravel()))
    pose = Pose([0.1, 0.2, 0.3], [0, 0, 0, 1])
    got = depth_frame(wire(image), wire(info), pose).points()
    want = DepthFrame(depth_mm * 1e-3, k, pose).points()
    np.testing.assert_array_equal(got, want)
    assert len(got) == int((depth_mm > 0).sum())


def test_transport_cost_is_measured(ros):
    from sslnbv.ros.transport import transport_cost_s

    seconds, why = transport_cost_s(n_points=30_000, repeats=10)
    assert why == "" and seconds is not None
    assert 0 < seconds < 0.02  # the bound on this machine


# -- the two nodes ----------------------------------------------------------------------------
def test_cycle_over_ros_equals_the_in_process_cycle(nodes, tmp_path):
    """15 views of RW planned by the learned planner node over the simulated robot node."""
    nodes.start("sim", "ros-sim", "--scenario", "rw", "--plant", "RT1", *SIM_QUIET)
    out = tmp_path / "ros"
    log = nodes.run("node", "ros-node", "--planner", "sslnbv", "--checkpoint", "s1-fold1",
                    "--scenario", "rw", "--plants", "RT1", "--out", str(out))
    assert "view 15/15" in log
    evaluate_planner(rw_small(), "sslnbv", tmp_path / "here", checkpoint="s1-fold1",
                     plants=("RT1",), reps=1, seed=0, workers=1)
    [over_ros], [here] = records(out), records(tmp_path / "here")
    assert len(here["views"]) == 15
    assert over_ros["views"] == here["views"]
    np.testing.assert_allclose(over_ros["recon_ratio"], here["recon_ratio"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(over_ros["ig"], here["ig"], rtol=0, atol=1e-6)
    assert json.loads((out / "summary.json").read_text())["views"] == 15


def test_recorded_bag_imports_to_the_in_process_views(nodes, tmp_path):
    """``rosbag record`` while the simulated robot visits every candidate, then
    ``import-bag`` and ``evaluate --dataset``: R and IG of the simulator's own cycle."""
    bag = tmp_path / "tour.bag"
    topics = ("/camera/depth/color/points", "/tf", "/tf_static")
    rec = nodes.start("record", "record", "-O", str(bag), *topics, program=("rosbag",))
    wait_for_subscribers(nodes.env["ROS_MASTER_URI"], topics, rec)
    nodes.run("sim", "ros-sim", "--scenario", "rw", "--plant", "RT1", "--seed", "7",
              "--tour", *SIM_QUIET)
    rec.send_signal(signal.SIGINT)
    rec.wait(20)
    # the `rosbag` wrapper returns at once on SIGINT, while its `record` child is still
    # closing the bag and renaming `tour.bag.active` to `tour.bag`
    deadline = time.monotonic() + 30.0
    while not bag.is_file() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert bag.is_file(), nodes.log("record")
    views = tmp_path / "views.json"
    from sslnbv.world.scenarios import write_views_file

    scen = rw_small()
    write_views_file(views, scen.candidates())
    data = tmp_path / "dataset"
    nodes.run("import", "import-bag", str(bag), "--frame", "base_link", "--views-file",
              str(views), "--cloud-topic", "/camera/depth/color/points", "--out", str(data),
              "--plant", "RT1")
    out = tmp_path / "eval"
    nodes.run("eval", "evaluate", "--scenario", "rw", "--dataset", str(data), "--planner",
              "random", "--plants", "RT1", "--reps", "1", "--out", str(out))
    [record] = records(out)
    source = SimulatedSource(load_plant_model("RT1"), scen,
                             Placement(scen.plant_base_m, 0.0), np.random.default_rng(7))
    cycle = ReconstructionCycle(source, scen.n_views)
    state = cycle.reset(record["views"][0])
    for view in record["views"][1:]:
        state = cycle.step(view)
    np.testing.assert_allclose(record["recon_ratio"], state.recon_ratio, rtol=0, atol=1e-6)
    np.testing.assert_allclose(record["ig"], state.ig, rtol=0, atol=1e-6)

