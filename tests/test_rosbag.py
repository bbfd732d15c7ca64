"""ROS bags into datasets: bags written here with rosbags (ROS 1 and ROS 2) from the
simulated RW camera replay with the simulator's R; bad bags fail with one clear line."""

from __future__ import annotations

import dataclasses
from dataclasses import replace

import numpy as np
import pytest

from conftest import SMALL_CAMERA
from sslnbv.env.cycle import ReconstructionCycle
from sslnbv.geometry.pose import Pose
from sslnbv.world.scenarios import get_scenario, write_views_file
from sslnbv.world.sensor import DepthCamera, RaycastScene, SimulatedCamera, place_mesh
from sslnbv.world.sources import DatasetSource, SimulatedSource
from test_cli import invoke

pytest.importorskip("rosbags")
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

TF_MESSAGE = ("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")

CLOUD = "/camera/depth/points"
CAMERA_FRAME = "camera_depth_optical_frame"
SEQUENCE = (4, 17, 30, 0, 9, 25, 12, 21, 2, 32, 7, 14, 19, 27, 5)


@pytest.fixture(scope="module")
def rw_small():
    return replace(get_scenario("rw"), camera=SMALL_CAMERA)


class BagWriter:
    """A bag of the ROS 1 (``.bag`` file) or ROS 2 (directory) format."""

    def __init__(self, path, ros1: bool) -> None:
        if ros1:
            from rosbags.rosbag1 import Writer

            self.store, self.writer = get_typestore(Stores.ROS1_NOETIC), Writer(path)
            self.serialize = self.store.serialize_ros1
        else:
            from rosbags.rosbag2 import Writer

            self.store, self.writer = get_typestore(Stores.ROS2_HUMBLE), Writer(path, version=9)
            self.serialize = self.store.serialize_cdr
        self.store.register(get_types_from_msg(*TF_MESSAGE))
        self.types, self.conns = self.store.types, {}

    def __enter__(self):
        self.writer.open()
        return self

    def __exit__(self, *exc):
        self.writer.close()

    def write(self, topic: str, msg, stamp_ns: int) -> None:
        if topic not in self.conns:
            self.conns[topic] = self.writer.add_connection(topic, msg.__msgtype__,
                                                           typestore=self.store)
        self.writer.write(self.conns[topic], stamp_ns, self.serialize(msg, msg.__msgtype__))

    def header(self, stamp_ns: int, frame: str):
        t = self.types
        stamp = t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
        names = {f.name for f in dataclasses.fields(t["std_msgs/msg/Header"])}
        extra = {"seq": 0} if "seq" in names else {}
        return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame, **extra)

    def tf(self, stamp_ns: int, parent: str, child: str, pose: Pose, static: bool = False):
        t = self.types
        x, y, z = pose.position_m
        qx, qy, qz, qw = pose.quaternion_xyzw
        transform = t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
            rotation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))
        stamped = t["geometry_msgs/msg/TransformStamped"](
            header=self.header(stamp_ns, parent), child_frame_id=child, transform=transform)
        self.write("/tf_static" if static else "/tf",
                   t["tf2_msgs/msg/TFMessage"](transforms=[stamped]), stamp_ns)

    def cloud(self, stamp_ns: int, points: np.ndarray, topic: str = CLOUD) -> None:
        """x, y, z as FLOAT64 plus a FLOAT32 intensity: padding the reader must skip."""
        t = self.types
        cells = np.zeros(len(points), dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"),
                                             ("i", "<f4")])
        cells["x"], cells["y"], cells["z"] = points.T
        fields = [t["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=d, count=1)
                  for n, o, d in (("x", 0, 8), ("y", 8, 8), ("z", 16, 8), ("i", 24, 7))]
        step = cells.dtype.itemsize
        msg = t["sensor_msgs/msg/PointCloud2"](
            header=self.header(stamp_ns, CAMERA_FRAME), height=1, width=len(points),
            fields=fields, is_bigendian=False, point_step=step, row_step=step * len(points),
            data=np.frombuffer(cells.tobytes(), dtype=np.uint8), is_dense=False)
        self.write(topic, msg, stamp_ns)


def record(path, ros1: bool, scenario, toy, placement, with_tf: bool = True) -> None:
    """The simulated RW camera at every candidate (noise drawn in view order, as the
    simulator draws it), plus captures on the way between views that must not be used."""
    cam = SimulatedCamera(DepthCamera(scenario.camera, scenario.processing, scenario.noise),
                          RaycastScene(place_mesh(toy, placement.offset_m, placement.theta_deg),
                                       toy.triangles), np.random.default_rng(0))
    base = Pose(np.zeros(3), np.array([0, 0, 0, 1.0]))
    with BagWriter(path, ros1) as bag:
        if with_tf:
            bag.tf(0, "world", "base_link", base, static=True)
        for i, pose in enumerate(scenario.candidates()):
            cam.move_to(pose)
            frame = cam.capture()
            stamp = (i + 1) * 10**9
            for dt, at in ((0, pose), (4 * 10**8, Pose(pose.position_m + 0.2,
                                                         pose.quaternion_xyzw))):
                if with_tf:
                    bag.tf(stamp + dt, "base_link", CAMERA_FRAME, at)
                bag.cloud(stamp + dt, frame.camera_points())


def r_curve(source, n_views: int) -> tuple[list[float], list[float]]:
    cycle = ReconstructionCycle(source, n_views)
    state = cycle.reset(SEQUENCE[0])
    for v in SEQUENCE[1:n_views]:
        state = cycle.step(v)
    return state.recon_ratio, state.ig


@pytest.mark.parametrize("ros1", (True, pytest.param(False, marks=pytest.mark.slow)),
                         ids=("ros1", "ros2"))  # the ROS 2 bag: the same replay again
def test_a_bag_replays_with_the_simulators_r(tmp_path, toy, rw_small, ros1):
    placement = rw_small.placements()[1]
    bag = tmp_path / ("run.bag" if ros1 else "run")
    record(bag, ros1, rw_small, toy, placement)
    views = tmp_path / "views.json"
    write_views_file(views, rw_small.candidates())
    code, out = invoke("import-bag", bag, "--cloud-topic", CLOUD, "--frame", "world",
                       "--views-file", views, "--plant", "toy", "--pose", "p1",
                       "--out", tmp_path / "data")
    assert code == 0, out
    assert "33 of 33 views" in " ".join(out.split())
    sim = SimulatedSource(toy, rw_small, placement, np.random.default_rng(0))
    replay = DatasetSource(tmp_path / "data", "toy", "p1", rw_small.with_views_file(views))
    (r_sim, ig_sim), (r_bag, ig_bag) = r_curve(sim, 15), r_curve(replay, 15)
    assert r_sim[-1] > 0.5 and r_sim[0] < r_sim[-1]
    np.testing.assert_allclose(r_bag, r_sim, atol=1e-9)
    np.testing.assert_allclose(ig_bag, ig_sim, atol=1e-9)


@pytest.fixture(scope="module")
def four_view_bags(tmp_path_factory, toy, rw_small):
    s = replace(rw_small, custom_views=rw_small.candidates()[:4])
    d = tmp_path_factory.mktemp("bags")
    record(d / "good.bag", True, s, toy, s.placements()[0])
    record(d / "no_tf.bag", True, s, toy, s.placements()[0], with_tf=False)
    write_views_file(d / "views.json", s.candidates())
    return d


@pytest.mark.parametrize("bag, extra, message", [
    ("no_tf.bag", (), "no transform from camera frame 'camera_depth_optical_frame' to "
                      "'world'"),
    ("good.bag", ("--frame", "map"), "to 'map'"),
    ("good.bag", ("--cloud-topic", "/nope"), "no topic '/nope'; the bag has: "
                                             "/camera/depth/points"),
    ("good.bag", ("--cloud-topic", "/tf"), "is tf2_msgs/msg/TFMessage, not"),
    ("missing.bag", (), "bag not found"),
    ("views.json", (), "not a readable ROS 1 or ROS 2 bag"),
])
def test_bad_bags_fail_with_one_clear_line(four_view_bags, tmp_path, bag, extra, message):
    args = {"--cloud-topic": CLOUD, "--frame": "world"}
    args.update(dict(zip(extra[::2], extra[1::2], strict=True)))
    code, out = invoke("import-bag", four_view_bags / bag, *sum(args.items(), ()),
                       "--views-file", four_view_bags / "views.json", "--out", tmp_path / "d")
    assert code == 2, out
    assert message in " ".join(out.split()) and "Traceback" not in out


def test_depth_images_with_camera_info_import_like_clouds(tmp_path, toy, rw_small):
    s = replace(rw_small, noise=None, custom_views=rw_small.candidates()[10:14])
    placement = s.placements()[0]
    cam = SimulatedCamera(DepthCamera(s.camera, s.processing), RaycastScene(
        place_mesh(toy, placement.offset_m, placement.theta_deg), toy.triangles))
    w, h, f = s.camera.width_px, s.camera.height_px, s.camera.focal_px
    with BagWriter(tmp_path / "depth", ros1=False) as bag:
        t = bag.types
        info = t["sensor_msgs/msg/CameraInfo"](
            header=bag.header(0, CAMERA_FRAME), height=h, width=w, distortion_model="plumb_bob",
            d=np.zeros(5), k=np.array([f, 0, w / 2 - 0.5, 0, f, h / 2 - 0.5, 0, 0, 1]),
            r=np.eye(3).ravel(), p=np.zeros(12), binning_x=0, binning_y=0,
            roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0,
                                                      width=0, do_rectify=False))
        bag.write("/camera/depth/camera_info", info, 0)
        for i, pose in enumerate(s.candidates()):
            cam.move_to(pose)
            depth = np.nan_to_num(cam.capture().depth_m, posinf=0.0).astype("<f4")
            stamp = (i + 1) * 10**9
            bag.tf(stamp, "world", CAMERA_FRAME, pose)
            bag.write("/camera/depth/image_rect_raw", t["sensor_msgs/msg/Image"](
                header=bag.header(stamp, CAMERA_FRAME), height=h, width=w, encoding="32FC1",
                is_bigendian=0, step=4 * w, data=np.frombuffer(depth.tobytes(), np.uint8)),
                stamp)
    write_views_file(tmp_path / "views.txt", s.candidates())
    code, out = invoke("import-bag", tmp_path / "depth", "--depth-topic",
                       "/camera/depth/image_rect_raw", "--camera-info-topic",
                       "/camera/depth/camera_info", "--frame", "world", "--views-file",
                       tmp_path / "views.txt", "--out", tmp_path / "data")
    assert code == 0, out
    sim = SimulatedSource(toy, s, placement, np.random.default_rng(0))
    replay = DatasetSource(tmp_path / "data", "plant", "pose0", s)
    for v in range(4):
        assert len(sim.capture(v)) > 50
        np.testing.assert_allclose(replay.capture(v), sim.capture(v), atol=1e-6)
