"""Messages <-> arrays and poses, for ROS 1 and ROS 2 alike.

The functions take and fill message *objects* by their field names only, so the same
code serves rospy (ROS 1), rclpy (ROS 2, ``examples/ros2_node.py``) and the ``rosbags``
reader of :mod:`sslnbv.world.rosbag`, whose readers (PointCloud2 and depth images to
arrays, transforms to poses, stamps, K of a CameraInfo) are the ones re-exported here:
each conversion is written once. Nothing here imports ROS.

A pose's quaternion is x, y, z, w in :class:`~sslnbv.geometry.pose.Pose` and in
``geometry_msgs``: the components are copied by name, never reordered.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sslnbv.geometry.pose import Pose
from sslnbv.world.rosbag import camera_matrix, cloud_points, depth_image, stamp_ns, transform_pose
from sslnbv.world.sensor import CloudFrame, DepthFrame

__all__ = ["FLOAT32", "camera_matrix", "cloud_points", "depth_frame", "depth_image",
           "fill_cloud", "fill_pose", "fill_stamp", "fill_transform", "msg_pose",
           "stamp_ns", "transform_pose", "cloud_frame"]

FLOAT32 = 7
"""``sensor_msgs/PointField.FLOAT32``."""


def fill_cloud(msg: Any, field_type: type, points: np.ndarray, frame_id: str) -> Any:
    """Fill ``msg`` (an empty ``sensor_msgs/PointCloud2``) with (n, 3) ``points`` as
    float32 x, y, z (12 bytes a point, little-endian, unorganised: height 1), as
    ``realsense2_camera`` publishes them; ``field_type`` is the ``PointField`` class.
    The header stamp is left to the caller."""
    xyz = np.ascontiguousarray(np.asarray(points, dtype="<f4").reshape(-1, 3))
    msg.header.frame_id = frame_id
    msg.height, msg.width = 1, len(xyz)
    msg.fields = [_field(field_type, name, 4 * i) for i, name in enumerate("xyz")]
    msg.is_bigendian, msg.point_step = False, 12
    msg.row_step = 12 * len(xyz)
    msg.is_dense = bool(np.isfinite(xyz).all())
    msg.data = xyz.tobytes()
    return msg


def _field(field_type: type, name: str, offset: int) -> Any:
    f = field_type()
    f.name, f.offset, f.datatype, f.count = name, offset, FLOAT32, 1
    return f


def fill_stamp(stamp: Any, ns: int) -> Any:
    """Set a ``Time`` message (ROS 1 ``secs``/``nsecs`` or ROS 2 ``sec``/``nanosec``) to
    ``ns`` nanoseconds."""
    sec, nsec = divmod(int(ns), 1_000_000_000)
    if hasattr(stamp, "nanosec"):
        stamp.sec, stamp.nanosec = sec, nsec
    else:
        stamp.secs, stamp.nsecs = sec, nsec
    return stamp


def fill_pose(msg: Any, pose: Pose) -> Any:
    """Set a ``geometry_msgs/Pose`` to ``pose``."""
    p, q = pose.position_m, pose.quaternion_xyzw
    msg.position.x, msg.position.y, msg.position.z = (float(v) for v in p)
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = (
        float(v) for v in q)
    return msg


def msg_pose(msg: Any) -> Pose:
    """The :class:`Pose` of a ``geometry_msgs/Pose``."""
    p, q = msg.position, msg.orientation
    return Pose(np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w]))


def fill_transform(msg: Any, pose: Pose, parent: str, child: str, ns: int) -> Any:
    """Set a ``geometry_msgs/TransformStamped``: ``child`` at ``pose`` in ``parent`` at
    stamp ``ns``."""
    msg.header.frame_id, msg.child_frame_id = parent, child
    fill_stamp(msg.header.stamp, ns)
    t, r = msg.transform.translation, msg.transform.rotation
    t.x, t.y, t.z = (float(v) for v in pose.position_m)
    r.x, r.y, r.z, r.w = (float(v) for v in pose.quaternion_xyzw)
    return msg


def cloud_frame(cloud: Any, camera_pose: Pose) -> CloudFrame:
    """A capture of the sensor protocol from a ``PointCloud2`` and the pose of its frame
    at its stamp (NaN points dropped)."""
    return CloudFrame(cloud_points(cloud), camera_pose)


def depth_frame(image: Any, info: Any, camera_pose: Pose) -> DepthFrame:
    """A capture from a depth ``Image`` (32FC1 m, 16UC1 mm) with its ``CameraInfo``."""
    return DepthFrame(depth_image(image), camera_matrix(info), camera_pose)
