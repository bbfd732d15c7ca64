"""The sensor protocol (:mod:`sslnbv.world.robot`) over ROS 1: any arm and depth camera
that speak these topics is a driver of every sslnbv command.

``move_to(pose)`` publishes a ``geometry_msgs/PoseStamped`` goal of the camera's optical
frame in the base frame and waits for ``std_msgs/Bool`` on the arrival topic (False: the
arm cannot reach it); ``capture()`` waits for the first ``sensor_msgs/PointCloud2``
stamped after the goal was sent, refuses one in another frame than the optical one, and
places it with the TF transform at its stamp. Each failure raises an error that the
sensor source counts as a dropped view (:data:`sslnbv.world.robot.CAPTURE_ERRORS`), with
one line saying what was missing; the cycle goes on.

Robot and planner must share a clock (NTP or chrony between machines), as TF at capture
stamps needs anyway. ``--sensor sslnbv.ros.driver:make_sensor`` hands it to ``sslnbv
evaluate`` or ``sslnbv train``; ``sslnbv ros-node`` uses it too.
"""

from __future__ import annotations

import json
import logging
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from sslnbv.geometry.pose import Pose
from sslnbv.ros.convert import cloud_frame, fill_pose, fill_stamp, stamp_ns, transform_pose
from sslnbv.ros.params import RosParams
from sslnbv.ros.runtime import import_rospy, master_online
from sslnbv.world.scenarios import Placement, Scenario
from sslnbv.world.sensor import CloudFrame

log = logging.getLogger(__name__)

SENSOR_SPEC = "sslnbv.ros.driver:make_sensor"
"""This driver as a ``--sensor`` (``module:factory``)."""
LATE_TF_S = 0.05
"""A transform that comes this much later than its cloud is logged."""


class NodeShutdown(Exception):
    """The node is shutting down (not a dropped view: the run ends)."""


class RosSensor:
    """An arm with a depth camera over ROS topics and TF (see the module doc)."""

    def __init__(self, params: RosParams) -> None:
        rospy = import_rospy()
        import tf2_ros
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import PointCloud2
        from std_msgs.msg import Bool, String

        self.rospy, self.p, self._tf2 = rospy, params, tf2_ros
        self._msg = {"goal": PoseStamped, "cycle": String}
        self.tf = tf2_ros.Buffer(cache_time=rospy.Duration(120))
        self._listener = tf2_ros.TransformListener(self.tf)
        self._goal = rospy.Publisher(params.goal_topic, PoseStamped, queue_size=1)
        self._cycle = rospy.Publisher(params.cycle_topic, String, queue_size=1, latch=True)
        self._cond = threading.Condition()
        self._arrival: bool | None = None
        self._cloud: Any = None
        self._placed: str | None = None
        self._since_ns = 0
        self._cycles = self.goals = 0
        self._rng_state: dict | None = None
        self._master_lost = False
        rospy.Subscriber(params.arrived_topic, Bool, self._on_arrived, queue_size=1)
        rospy.Subscriber(params.cloud_topic, PointCloud2, self._on_cloud, queue_size=1,
                         buff_size=2**26)
        rospy.Subscriber(params.placed_topic, String, self._on_placed, queue_size=1)

    # -- callbacks (rospy's threads) ------------------------------------------------------
    def _on_arrived(self, msg: Any) -> None:
        with self._cond:
            self._arrival = bool(msg.data)
            self._cond.notify_all()

    def _on_cloud(self, msg: Any) -> None:
        if stamp_ns(msg.header) >= self._since_ns:
            with self._cond:
                self._cloud = msg
                self._cond.notify_all()

    def _on_placed(self, msg: Any) -> None:
        with self._cond:
            self._placed = str(msg.data)
            self._cond.notify_all()

    def _wait(self, ready: Callable[[], bool], timeout_s: float) -> bool:
        """Wait until ``ready()`` (under the lock), at most ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not ready():
                if self.rospy.is_shutdown():
                    raise NodeShutdown("the ROS node is shutting down")
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.1))
        return True

    # -- the sensor protocol --------------------------------------------------------------
    def seed_cycle(self, rng: np.random.Generator) -> None:
        """Keep the cycle's sensor generator state for :meth:`begin_cycle` to hand to a
        simulated robot, which then draws the noise the in-process simulator would."""
        self._rng_state = dict(rng.bit_generator.state)

    def begin_cycle(self, plant: str, placement: Placement | None) -> None:
        """Ask for ``plant`` at ``placement`` on the cycle topic; where a node listens
        (a simulated robot), wait until it says the plant stands."""
        self._cycles += 1
        cycle_id = f"{self.rospy.get_name()}:{self._cycles}"
        body: dict[str, Any] = {"id": cycle_id, "plant": plant, "rng": self._rng_state}
        if placement is not None:
            body.update(offset_m=list(placement.offset_m), theta_deg=placement.theta_deg)
        self._rng_state = None
        self._wait_for_robot()
        with self._cond:
            self._placed = None
        self._cycle.publish(self._msg["cycle"](data=json.dumps(body)))
        where = (f"at {placement.label()}" if placement is not None else "")
        if self._cycle.get_num_connections() == 0:
            log.info("cycle %s: place plant %s %s (nobody listens on %s)", cycle_id, plant,
                     where, self.p.cycle_topic)
        elif not self._wait(lambda: self._placed == cycle_id, self.p.placement_timeout_s):
            log.warning("cycle %s: nobody confirmed plant %s %s on %s within %.1f s: going on",
                        cycle_id, plant, where, self.p.placed_topic, self.p.placement_timeout_s)

    def move_to(self, pose: Pose) -> None:
        self._check_master()
        self._wait_for_robot()
        self.goals += 1
        goal = self._msg["goal"]()
        goal.header.frame_id = self.p.base_frame
        now = self.rospy.get_rostime().to_nsec()
        fill_stamp(goal.header.stamp, now)
        fill_pose(goal.pose, pose)
        with self._cond:
            self._arrival, self._cloud, self._since_ns = None, None, now
        self._goal.publish(goal)
        where = f"goal {self.goals} {_short(pose)}"
        if not self._wait(lambda: self._arrival is not None, self.p.arrival_timeout_s):
            raise TimeoutError(f"{where}: no arrival on {self.p.arrived_topic} within "
                               f"{self.p.arrival_timeout_s} s")
        if not self._arrival:
            raise RuntimeError(f"{where}: the arm cannot reach it")

    def capture(self) -> CloudFrame:
        p = self.p
        if not self._wait(lambda: self._cloud is not None, p.cloud_timeout_s):
            raise TimeoutError(f"goal {self.goals}: no cloud on {p.cloud_topic} within "
                               f"{p.cloud_timeout_s} s of arrival")
        msg = self._cloud
        frame = msg.header.frame_id.lstrip("/")
        if frame != p.cloud_frame:
            raise RuntimeError(f"goal {self.goals}: cloud in frame {frame!r}, not the optical "
                               f"frame {p.cloud_frame!r} (ROS parameter ~cloud_frame)")
        return cloud_frame(msg, self._camera_pose(frame, msg.header.stamp))

    def _camera_pose(self, frame: str, stamp: Any) -> Pose:
        tf2 = self._tf2
        t0 = time.monotonic()
        try:
            t = self.tf.lookup_transform(self.p.base_frame, frame, stamp,
                                         self.rospy.Duration(self.p.tf_timeout_s))
        except (tf2.LookupException, tf2.ConnectivityException,
                tf2.ExtrapolationException, tf2.TransformException) as err:
            raise TimeoutError(f"goal {self.goals}: no transform {self.p.base_frame} -> "
                               f"{frame} at the cloud's stamp {stamp.to_sec():.3f} within "
                               f"{self.p.tf_timeout_s} s ({type(err).__name__})") from None
        late = time.monotonic() - t0
        if late > LATE_TF_S:
            log.info("goal %d: the transform at the cloud's stamp came %.2f s after it",
                     self.goals, late)
        return transform_pose(t.transform)

    # -- the robot's presence and the master ----------------------------------------------
    def _wait_for_robot(self) -> None:
        """Wait (the arrival timeout at most) until a node listens for goals: a goal sent
        before the connection is made would be lost."""
        if self._goal.get_num_connections() > 0:
            return
        deadline = time.monotonic() + self.p.arrival_timeout_s
        while self._goal.get_num_connections() == 0:
            if self.rospy.is_shutdown():
                raise NodeShutdown("the ROS node is shutting down")
            if time.monotonic() > deadline:
                raise TimeoutError(f"no robot listens on {self.p.goal_topic} (waited "
                                   f"{self.p.arrival_timeout_s} s)")
            time.sleep(0.05)

    def _check_master(self) -> None:
        import rosgraph

        uri = rosgraph.get_master_uri()
        online = master_online(uri)
        if not online and not self._master_lost:
            log.warning("the ROS master at %s is gone: going on over the connections "
                        "already made (no new node can join until it is back and the "
                        "nodes restart)", uri)
        elif online and self._master_lost:
            log.info("the ROS master at %s answers again", uri)
        self._master_lost = not online


def _short(pose: Pose) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in pose.position_m) + ")"


_SENSORS: list[RosSensor] = []


def ensure_node(name: str = "sslnbv_sensor", argv: list[str] | None = None) -> Any:
    """rospy with this process's node started (once; an anonymous ``name`` node where
    none was)."""
    rospy = import_rospy()
    if not rospy.core.is_initialized():
        rospy.init_node(name, argv=argv, anonymous=argv is None, disable_signals=True)
        _log_to_stderr()
    return rospy


def _log_to_stderr() -> None:
    """sslnbv's log lines (a dropped view, a fault) on stderr, one line each: rospy's
    logging set-up would otherwise keep them in its log files only."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("[%(levelname)s] %(name)s: %(message)s"))
    root = logging.getLogger("sslnbv")
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    root.propagate = False


def make_sensor(scenario: Scenario) -> RosSensor:
    """The ``--sensor sslnbv.ros.driver:make_sensor`` factory: this process's one
    driver, its parameters read from the node's private ROS parameters."""
    del scenario  # the views come in the base frame; nothing else is needed
    if not _SENSORS:
        rospy = ensure_node()
        _SENSORS.append(RosSensor(RosParams.from_server(rospy)))
    return _SENSORS[0]
