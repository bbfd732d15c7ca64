"""What one view costs on the wire (``sslnbv bench``'s ``ros_transport_s``).

A 30k-point cloud is turned into a ``PointCloud2``, published with its ``/tf`` transform,
received by a subscriber, turned back into an array and placed with a TF lookup at its
stamp: the median wall time of that round over a private master on loopback. It runs in
a child process (``python -m sslnbv.ros.transport``), so the caller never becomes a ROS
node.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

N_POINTS = 30_000
"""Points of the cloud (an RW view before its filters, about)."""


def transport_cost_s(n_points: int = N_POINTS, repeats: int = 30,
                     timeout_s: float = 60.0) -> tuple[float | None, str]:
    """(median seconds of a round, "") where ROS 1 is installed, else (None, why)."""
    from sslnbv.ros.runtime import private_master, ros_available, ros_env

    ok, why = ros_available()
    if not ok:
        return None, why
    with tempfile.TemporaryDirectory() as home, private_master(Path(home)) as master:
        env = dict(ros_env(master.uri), ROS_HOME=home)
        src = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = os.pathsep.join([src, env.get("PYTHONPATH", "")])
        out = subprocess.run([sys.executable, "-m", "sslnbv.ros.transport", str(n_points),
                              str(repeats)], env=env, capture_output=True, text=True,
                             timeout=timeout_s)
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    if out.returncode != 0 or not lines:
        tail = (out.stderr.strip().splitlines() or ["no output"])[-1]
        return None, f"the transport probe failed: {tail}"
    return float(json.loads(lines[-1])["median_s"]), ""


def _measure(n_points: int, repeats: int) -> float:
    """In a ROS node: the median round of the module doc."""
    from sslnbv.ros.convert import cloud_frame, fill_cloud, fill_transform, transform_pose
    from sslnbv.ros.driver import ensure_node

    rospy = ensure_node("sslnbv_transport_probe", ["sslnbv_transport_probe"])
    import tf2_ros
    from geometry_msgs.msg import TransformStamped
    from sensor_msgs.msg import PointCloud2, PointField

    from sslnbv.geometry.pose import look_at

    points = np.random.default_rng(0).uniform(-0.3, 0.3, (n_points, 3)) + [0.0, 0.0, 0.5]
    pose = look_at(np.array([0.4, 0.0, 1.0]), np.array([0.9, 0.0, 1.0]))
    got = threading.Event()
    box: list = []

    def on_cloud(msg: PointCloud2) -> None:
        box.append(msg)
        got.set()

    pub = rospy.Publisher("/probe/points", PointCloud2, queue_size=1)
    rospy.Subscriber("/probe/points", PointCloud2, on_cloud, queue_size=1, buff_size=2**26)
    tf = tf2_ros.Buffer()
    tf2_ros.TransformListener(tf)
    send = tf2_ros.TransformBroadcaster()
    deadline = time.monotonic() + 10
    while pub.get_num_connections() == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.3)
    rounds = []
    for _ in range(repeats + 3):
        got.clear()
        box.clear()
        now = rospy.get_rostime()
        t0 = time.perf_counter()
        send.sendTransform(fill_transform(TransformStamped(), pose, "base_link",
                                          "camera_depth_optical_frame", now.to_nsec()))
        msg = fill_cloud(PointCloud2(), PointField, points, "camera_depth_optical_frame")
        msg.header.stamp = now
        pub.publish(msg)
        if not got.wait(5):
            raise TimeoutError("the probe's cloud did not come back within 5 s")
        back = box[0]
        t = tf.lookup_transform("base_link", back.header.frame_id, back.header.stamp,
                                rospy.Duration(1.0))
        cloud_frame(back, transform_pose(t.transform)).points()
        rounds.append(time.perf_counter() - t0)
    rospy.signal_shutdown("done")
    return float(np.median(rounds[3:]))  # the first rounds open the connections


if __name__ == "__main__":
    n, r = (int(a) for a in sys.argv[1:3])
    print(json.dumps({"median_s": _measure(n, r)}))
