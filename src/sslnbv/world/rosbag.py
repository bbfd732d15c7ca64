"""ROS 1 and ROS 2 bags into a dataset (``sslnbv import-bag``), without a ROS install.

The bag holds the camera's clouds (``sensor_msgs/PointCloud2``, or depth images
``sensor_msgs/Image`` with their ``sensor_msgs/CameraInfo``) and the robot's ``/tf`` and
``/tf_static``. Each capture is placed in the candidates' frame through TF at its header
stamp, matched to the nearest candidate view, and the closest capture of every view is
replayed through the sensor protocol, so the scenario's filters treat it as live data.
Reading needs the optional ``rosbags`` package: ``pip install 'sslnbv[ros]'``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sslnbv.geometry.pose import Pose
from sslnbv.spec import Spec, option
from sslnbv.world.dataset import collect_dataset
from sslnbv.world.robot import SensorSource
from sslnbv.world.scenarios import Scenario
from sslnbv.world.sensor import CloudFrame, DepthFrame

TF_TOPICS = ("/tf", "/tf_static")
TF_MESSAGE = ("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
"""The definition of tf2_msgs/TFMessage, for ROS 2 bags that do not embed theirs."""
FIELD_TYPES = {7: "f4", 8: "f8"}
"""PointField datatypes of x, y, z we read: FLOAT32 and FLOAT64."""
DEPTH_SCALE = {"32FC1": (np.float32, 1.0), "16UC1": (np.uint16, 1e-3), "mono16": (np.uint16, 1e-3)}
"""Image encodings of depth and their scale to metres."""


@dataclass(frozen=True)
class BagTopics(Spec):
    """What to read from a bag, and the names it takes in the dataset."""

    frame: str = option()
    """The TF frame the candidate views are given in (the robot base or world)."""
    cloud_topic: str | None = None
    """sensor_msgs/PointCloud2 in the camera's optical frame."""
    depth_topic: str | None = None
    """sensor_msgs/Image with depth (32FC1 in m, 16UC1 in mm), instead of clouds."""
    info_topic: str | None = option(None, flag="camera-info-topic")
    """sensor_msgs/CameraInfo of the depth images."""
    max_offset_m: float = option(0.05, low=0.0, flag="max-offset")
    """A capture farther than this from every candidate position (m) is not used."""
    tf_tolerance_s: float = option(0.5, low=0.0, cli=False)
    """A moving transform is looked up at most this far from a capture's stamp."""
    plant: str = "plant"
    """The plant's name in the dataset."""
    pose: str = "pose0"
    """The plant pose's name in the dataset."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if (self.cloud_topic is None) == (self.depth_topic is None):
            raise ValueError("give cloud_topic or depth_topic (with info_topic)")
        if self.depth_topic is not None and self.info_topic is None:
            raise ValueError("depth_topic needs info_topic for the intrinsics")


@dataclass
class TransformBuffer:
    """The transforms of ``/tf`` (over time) and ``/tf_static``, looked up along the tree."""

    static: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)
    moving: dict[tuple[str, str], list[tuple[int, np.ndarray]]] = field(default_factory=dict)

    def add(self, msg: Any, static: bool) -> None:
        for t in msg.transforms:
            edge = (_frame(t.header.frame_id), _frame(t.child_frame_id))
            m = transform_pose(t.transform).matrix
            if static:
                self.static[edge] = m
            else:
                self.moving.setdefault(edge, []).append((stamp_ns(t.header), m))

    def lookup(self, target: str, source: str, stamp_ns: int, tolerance_s: float) -> Pose:
        """The pose of frame ``source`` in frame ``target`` at ``stamp_ns``."""
        path = self._path(source, target)
        m = np.eye(4)
        for a, b in zip(path, path[1:], strict=False):
            if (b, a) in self.static or (b, a) in self.moving:
                m = self._edge(b, a, stamp_ns, tolerance_s) @ m
            else:
                m = np.linalg.inv(self._edge(a, b, stamp_ns, tolerance_s)) @ m
        return Pose.from_matrix(m)

    def _edge(self, parent: str, child: str, stamp_ns: int, tolerance_s: float) -> np.ndarray:
        if (parent, child) in self.static:
            return self.static[(parent, child)]
        stamp, m = min(self.moving[(parent, child)], key=lambda s: abs(s[0] - stamp_ns))
        gap = abs(stamp - stamp_ns)
        if gap > tolerance_s * 1e9:
            raise ValueError(f"no transform {parent} -> {child} within {tolerance_s} s of a "
                             f"capture at {stamp_ns / 1e9:.3f} s (nearest {gap / 1e9:.3f} s away)")
        return m

    def _path(self, source: str, target: str) -> list[str]:
        links: dict[str, set[str]] = {}
        for parent, child in [*self.static, *self.moving]:
            links.setdefault(parent, set()).add(child)
            links.setdefault(child, set()).add(parent)
        previous: dict[str, str] = {source: source}
        queue = deque([source])
        while queue and target not in previous:
            frame = queue.popleft()
            for nxt in sorted(links.get(frame, ())):
                if nxt not in previous:
                    previous[nxt] = frame
                    queue.append(nxt)
        if target not in previous:
            known = ", ".join(sorted(links)) or "none"
            raise ValueError(f"no transform from camera frame {source!r} to {target!r} in "
                             f"/tf or /tf_static (frames in the bag: {known})")
        path = [target]
        while path[-1] != source:
            path.append(previous[path[-1]])
        return path[::-1]


class BagPlayback:
    """The matched captures of a bag as a sensor: ``move_to`` a candidate selects its
    capture, ``capture`` returns it (None where no capture matched the view)."""

    def __init__(self, frames: dict[int, CloudFrame | DepthFrame],
                 candidates: tuple[Pose, ...]) -> None:
        self._frames = {tuple(candidates[i].to_list()): f for i, f in frames.items()}
        self._at: tuple[float, ...] | None = None

    def move_to(self, pose: Pose) -> None:
        self._at = tuple(pose.to_list())

    def capture(self) -> CloudFrame | DepthFrame | None:
        return self._frames.get(self._at) if self._at is not None else None


def bag_to_dataset(bag: Path, out_dir: Path, scenario: Scenario, topics: BagTopics
                   ) -> dict[int, float]:
    """Write the dataset ``out_dir`` (views ``scenario.candidates()``) from one bag of one
    plant placement (``topics.plant``, ``topics.pose``); returns the matched views and
    their capture's distance (m)."""
    frames = read_captures(Path(bag), topics)
    matched = match_views(frames, scenario.candidates(), topics.max_offset_m)
    if not matched:
        raise ValueError(f"{bag}: none of its {len(frames)} captures lies within "
                         f"{topics.max_offset_m} m of a candidate view; check the frame "
                         f"{topics.frame!r} and the views file (the views must be in it)")
    playback = BagPlayback({i: frames[k] for i, (k, _) in matched.items()},
                           scenario.candidates())
    collect_dataset(out_dir, scenario,
                    {(topics.plant, topics.pose): SensorSource(playback, scenario)})
    return {i: d for i, (_, d) in sorted(matched.items())}


def match_views(frames: list[CloudFrame | DepthFrame], candidates: tuple[Pose, ...],
                max_offset_m: float) -> dict[int, tuple[int, float]]:
    """For each candidate view, the index of its closest capture and their distance: every
    capture goes to its nearest candidate, if within ``max_offset_m``."""
    cand = np.array([c.position_m for c in candidates])
    best: dict[int, tuple[int, float]] = {}
    for k, frame in enumerate(frames):
        dist = np.linalg.norm(cand - frame.pose.position_m, axis=1)
        view = int(np.argmin(dist))
        if dist[view] <= max_offset_m and (view not in best or dist[view] < best[view][1]):
            best[view] = (k, float(dist[view]))
    return best


def read_captures(bag: Path, topics: BagTopics) -> list[CloudFrame | DepthFrame]:
    """Every capture of the bag, posed in ``topics.frame`` through TF."""
    reader = _open_bag(bag)
    try:
        tf = TransformBuffer()
        for conn, msg in _messages(reader, TF_TOPICS):
            tf.add(msg, conn.topic == "/tf_static")
        frames = _captures(reader, bag, topics, tf)
    finally:
        reader.close()
    if not frames:
        raise ValueError(f"{bag}: no captures on {topics.cloud_topic or topics.depth_topic}")
    return frames


def _captures(reader: Any, bag: Path, topics: BagTopics, tf: TransformBuffer
              ) -> list[CloudFrame | DepthFrame]:
    available = {c.topic: c.msgtype for c in reader.connections}
    wanted = ({topics.cloud_topic: "PointCloud2"} if topics.cloud_topic
              else {topics.depth_topic: "Image", topics.info_topic: "CameraInfo"})
    for topic, kind in wanted.items():
        _check_topic(bag, available, str(topic), kind)
    k_matrix = None
    frames: list[CloudFrame | DepthFrame] = []
    for conn, msg in _messages(reader, tuple(wanted)):
        if conn.topic == topics.info_topic:
            k_matrix = camera_matrix(msg)
            continue
        if topics.depth_topic and k_matrix is None:
            continue  # no intrinsics yet
        pose = tf.lookup(topics.frame, _frame(msg.header.frame_id), stamp_ns(msg.header),
                         topics.tf_tolerance_s)
        frames.append(CloudFrame(cloud_points(msg), pose) if k_matrix is None
                      else DepthFrame(depth_image(msg), k_matrix, pose))
    return frames


def _messages(reader: Any, topics: tuple[str | None, ...]) -> Iterator[tuple[Any, Any]]:
    """(connection, message) on ``topics`` in time order (none where none is in the bag:
    an empty selection would read every topic)."""
    connections = [c for c in reader.connections if c.topic in topics]
    if connections:
        for conn, _, raw in reader.messages(connections=connections):
            yield conn, reader.deserialize(raw, conn.msgtype)


def _open_bag(bag: Path) -> Any:
    reader_cls, store, reader_error = _rosbags()
    if not bag.exists():
        raise FileNotFoundError(f"bag not found: {bag}")
    try:
        reader = reader_cls([bag], default_typestore=store)
        reader.open()
    except reader_error as err:
        raise ValueError(f"{bag} is not a readable ROS 1 or ROS 2 bag ({err})") from None
    return reader


def transform_pose(transform: Any) -> Pose:
    """The :class:`Pose` of a ``geometry_msgs/Transform`` (child frame in its parent)."""
    tr, q = transform.translation, transform.rotation
    return Pose(np.array([tr.x, tr.y, tr.z]), np.array([q.x, q.y, q.z, q.w]))


def camera_matrix(info: Any) -> np.ndarray:
    """(3, 3) K of a ``sensor_msgs/CameraInfo`` (ROS 2 and rosbags: ``k``; ROS 1: ``K``)."""
    return np.asarray(getattr(info, "k", getattr(info, "K", None)), dtype=np.float64
                      ).reshape(3, 3)


def cloud_points(msg: Any) -> np.ndarray:
    """(n, 3) x, y, z of a ``PointCloud2`` (float32 or float64 fields, any padding)."""
    fields = {f.name: f for f in msg.fields}
    if not {"x", "y", "z"} <= set(fields):
        raise ValueError(f"PointCloud2 without x, y, z fields (has {sorted(fields)})")
    order = ">" if msg.is_bigendian else "<"
    try:
        formats = [order + FIELD_TYPES[fields[a].datatype] for a in "xyz"]
    except KeyError:
        raise ValueError("PointCloud2 x, y, z must be FLOAT32 or FLOAT64") from None
    dtype = np.dtype({"names": list("xyz"), "formats": formats,
                      "offsets": [fields[a].offset for a in "xyz"],
                      "itemsize": msg.point_step})
    rows = _byte_array(msg.data).reshape(msg.height, msg.row_step)
    cells = np.ascontiguousarray(rows[:, :msg.width * msg.point_step]).view(dtype).reshape(-1)
    return np.stack([cells[a].astype(np.float64) for a in "xyz"], axis=1)


def depth_image(msg: Any) -> np.ndarray:
    """(h, w) depth in metres of a ``sensor_msgs/Image`` (32FC1 m, 16UC1 mm)."""
    if msg.encoding not in DEPTH_SCALE:
        raise ValueError(f"depth image encoding {msg.encoding!r} not supported; "
                         f"use one of {', '.join(DEPTH_SCALE)}")
    kind, scale = DEPTH_SCALE[msg.encoding]
    dtype = np.dtype(kind).newbyteorder(">" if msg.is_bigendian else "<")
    rows = _byte_array(msg.data).reshape(msg.height, msg.step)
    pixels = np.ascontiguousarray(rows[:, :msg.width * dtype.itemsize]).view(dtype)
    return pixels.astype(np.float64) * scale


def _byte_array(data: Any) -> np.ndarray:
    """A message's ``uint8[]`` as an array: bytes in rospy, arrays or lists elsewhere."""
    if isinstance(data, bytes | bytearray | memoryview):
        return np.frombuffer(data, dtype=np.uint8)
    return np.asarray(data, dtype=np.uint8)


def _check_topic(bag: Path, available: dict[str, str], topic: str, kind: str) -> None:
    if topic not in available:
        listed = ", ".join(f"{t} ({m})" for t, m in sorted(available.items())) or "none"
        raise ValueError(f"{bag}: no topic {topic!r}; the bag has: {listed}")
    if not available[topic].endswith("/" + kind):
        raise ValueError(f"{bag}: topic {topic!r} is {available[topic]}, not sensor_msgs/{kind}")


def _frame(name: str) -> str:
    return name.lstrip("/")  # ROS 1 frames may start with a slash


def stamp_ns(header: Any) -> int:
    """A header's stamp in ns (ROS 2 and rosbags: ``sec``, ``nanosec``; ROS 1: ``secs``,
    ``nsecs``)."""
    t = header.stamp
    if hasattr(t, "nanosec"):
        return int(t.sec) * 1_000_000_000 + int(t.nanosec)
    return int(t.secs) * 1_000_000_000 + int(t.nsecs)


def _rosbags() -> tuple[Any, Any, type[Exception]]:
    try:
        from rosbags.highlevel import AnyReader, AnyReaderError
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    except ImportError:
        raise ValueError("reading bags needs the rosbags package: "
                         "pip install 'sslnbv[ros]'") from None
    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(*TF_MESSAGE))
    return AnyReader, store, AnyReaderError
