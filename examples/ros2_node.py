"""A ROS 2 node that runs an sslnbv planner on a real robot (not part of the package).

It is a driver of the sensor protocol (:mod:`sslnbv.world.robot`): ``move_to`` publishes
the next camera pose as a ``geometry_msgs/PoseStamped`` goal for your arm's motion stack
(MoveIt, a vendor driver) and waits for ``std_msgs/Bool`` on the arrival topic;
``capture`` takes the next ``sensor_msgs/PointCloud2`` and places it with TF at its stamp.

Needs a ROS 2 install (rclpy, tf2_ros, sensor_msgs_py) next to sslnbv. Either run a whole
reconstruction cycle with a planner::

    python examples/ros2_node.py --planner sslnbv --checkpoint run/checkpoint.pt \\
        --scenario rw --views-file views.txt --out fused.ply

or hand the driver to any sslnbv command::

    sslnbv evaluate --sensor examples/ros2_node.py:make_sensor --scenario rw ...
    sslnbv train --sensor examples/ros2_node.py:make_sensor --scenario rw ...

Topics, frames and timeouts are ROS parameters of the node ``sslnbv_nbv``, with the
names and defaults of ROS 1's ``sslnbv ros-node`` (:class:`sslnbv.ros.params.RosParams`);
the message conversions are those of :mod:`sslnbv.ros.convert`, shared with it. Untested:
no ROS 2 where sslnbv is tested (docs/robot.md).
"""

from __future__ import annotations

import argparse
import threading

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.duration import Duration
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.time import Time
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Bool
from tf2_ros import Buffer, TransformListener

from sslnbv.geometry.pose import Pose
from sslnbv.ros.convert import cloud_frame, fill_pose, transform_pose
from sslnbv.ros.params import RosParams
from sslnbv.world.scenarios import Scenario
from sslnbv.world.sensor import CloudFrame

USED = ("cloud_topic", "goal_topic", "arrived_topic", "base_frame", "cloud_frame",
        "arrival_timeout_s", "cloud_timeout_s", "tf_timeout_s")
PARAMETERS = {name: getattr(RosParams(), name) for name in USED}


class Ros2Sensor(Node):
    """The robot as an sslnbv sensor: move_to(pose) and capture() -> CloudFrame."""

    def __init__(self) -> None:
        super().__init__("sslnbv_nbv")
        for name, default in PARAMETERS.items():
            self.declare_parameter(name, default)
        self.p = {n: self.get_parameter(n).value for n in PARAMETERS}
        self.tf = Buffer()
        self._listener = TransformListener(self.tf, self)
        self._goal = self.create_publisher(PoseStamped, self.p["goal_topic"], 1)
        self._arrived, self._cloud = threading.Event(), threading.Event()
        self._last: PointCloud2 | None = None
        self._reached = False
        self.create_subscription(Bool, self.p["arrived_topic"], self._on_arrived, 1)
        self.create_subscription(PointCloud2, self.p["cloud_topic"], self._on_cloud, 1)

    def _on_arrived(self, msg: Bool) -> None:
        self._reached = bool(msg.data)  # False: the arm cannot reach the goal
        self._arrived.set()

    def _on_cloud(self, msg: PointCloud2) -> None:
        self._last = msg
        self._cloud.set()

    def move_to(self, pose: Pose) -> None:
        goal = PoseStamped()
        goal.header.frame_id = self.p["base_frame"]
        goal.header.stamp = self.get_clock().now().to_msg()
        fill_pose(goal.pose, pose)
        self._arrived.clear()
        self._goal.publish(goal)
        if not self._arrived.wait(self.p["arrival_timeout_s"]):
            raise TimeoutError(f"no arrival within {self.p['arrival_timeout_s']} s")
        if not self._reached:
            raise RuntimeError("the arm cannot reach this goal")

    def capture(self) -> CloudFrame:
        self._cloud.clear()  # a cloud taken after arrival, not one from the way
        if not self._cloud.wait(self.p["cloud_timeout_s"]):
            raise TimeoutError(f"no cloud on {self.p['cloud_topic']}")
        msg = self._last
        assert msg is not None
        if msg.header.frame_id.lstrip("/") != self.p["cloud_frame"]:
            raise RuntimeError(f"cloud in frame {msg.header.frame_id!r}, not "
                               f"{self.p['cloud_frame']!r}")
        t = self.tf.lookup_transform(self.p["base_frame"], msg.header.frame_id,
                                     Time.from_msg(msg.header.stamp),
                                     Duration(seconds=self.p["tf_timeout_s"]))
        return cloud_frame(msg, transform_pose(t.transform))


def make_sensor(scenario: Scenario) -> Ros2Sensor:
    """The ``--sensor examples/ros2_node.py:make_sensor`` factory: start rclpy, spin the
    node in a background thread, and return it."""
    rclpy.init()
    node = Ros2Sensor()
    executor = MultiThreadedExecutor()
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    return node


def main() -> None:
    from sslnbv.env.factory import CycleFactory
    from sslnbv.geometry.cloud import write_ply
    from sslnbv.planners.base import make_planner
    from sslnbv.world.scenarios import get_scenario

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--planner", default="sslnbv")
    ap.add_argument("--checkpoint", help="checkpoint of sslnbv / pcnbv")
    ap.add_argument("--scenario", default="rw")
    ap.add_argument("--views-file", help="candidate views in the base frame")
    ap.add_argument("--start-view", type=int, default=0)
    ap.add_argument("--out", default="fused.ply")
    args, _ = ap.parse_known_args()  # the rest are ROS arguments
    scenario = get_scenario(args.scenario, args.views_file)
    factory = CycleFactory(scenario, ("plant",), sensor=make_sensor(scenario))
    cycle = factory(np.random.default_rng(0))
    kwargs = {"checkpoint": args.checkpoint} if args.checkpoint else {}
    planner = make_planner(args.planner, **kwargs)
    planner.reset(cycle, np.random.default_rng(0))
    state = cycle.reset(args.start_view)
    while not cycle.done:
        state = cycle.step(planner.select(state))
        print(f"view {state.history[-1]}: IG {state.ig[-1]:.3f}, "
              f"{len(state.accumulated)} points")
    write_ply(args.out, state.accumulated)
    rclpy.shutdown()


if __name__ == "__main__":
    main()
