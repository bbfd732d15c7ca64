"""Topics, frames and timeouts of the robot interface: ROS parameters with the defaults a
RealSense (``realsense2_camera``) user expects. Both nodes read them as private
parameters (``_timeout_s:=5`` on the command line, ``rosparam set``, a launch file)."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from sslnbv.geometry.pose import Pose
from sslnbv.spec import Spec, option

OPTICAL_IN_BODY = Pose(np.zeros(3), np.array([-0.5, 0.5, -0.5, 0.5]))
"""A RealSense's ``camera_depth_optical_frame`` in its ``camera_depth_frame`` (REP 103:
the body frame looks along +x, the optical frame along +z with +y down)."""


@dataclass(frozen=True)
class RosParams:
    """The robot interface; each field is a private ROS parameter of the same name."""

    cloud_topic: str = "/camera/depth/color/points"
    """sensor_msgs/PointCloud2 of the camera, in ``cloud_frame``."""
    goal_topic: str = "/sslnbv/camera_goal"
    """geometry_msgs/PoseStamped: where the optical frame should go, in ``base_frame``."""
    arrived_topic: str = "/sslnbv/arrived"
    """std_msgs/Bool: True once the arm is at the goal, False for a goal it cannot reach."""
    cycle_topic: str = "/sslnbv/cycle"
    """std_msgs/String (JSON): the plant and placement a cycle wants (a simulated robot
    stands them; a real one leaves it to the operator)."""
    placed_topic: str = "/sslnbv/plant_placed"
    """std_msgs/String: the cycle id once the plant stands as asked."""
    base_frame: str = "base_link"
    """The TF frame of the candidate views (the robot's base)."""
    cloud_frame: str = "camera_depth_optical_frame"
    """The frame clouds must come in; a cloud in another frame is refused."""
    camera_link: str = "camera_link"
    """The camera's body frame (the simulated robot's hand-eye transform ends in it)."""
    depth_frame: str = "camera_depth_frame"
    """The depth sensor's body frame, between ``camera_link`` and ``cloud_frame``."""
    tool_frame: str = "tool0"
    """The arm's flange, moved by the simulated robot on ``/tf``."""
    arrival_timeout_s: float = 30.0
    """A goal not reached within this many seconds is dropped (its view is empty)."""
    cloud_timeout_s: float = 5.0
    """No cloud after arrival within this many seconds: the view is empty."""
    tf_timeout_s: float = 0.5
    """How long to wait for the transform at a cloud's stamp."""
    placement_timeout_s: float = 10.0
    """How long to wait for ``placed_topic`` where a node listens on ``cycle_topic``."""

    @classmethod
    def from_server(cls, rospy: Any) -> RosParams:
        """The private parameters of this node, defaults where unset."""
        values = {f.name: rospy.get_param("~" + f.name, getattr(cls, f.name))
                  for f in fields(cls)}
        bad = {k: v for k, v in values.items()
               if not isinstance(v, type(getattr(cls, k))) and not
               (isinstance(getattr(cls, k), float) and isinstance(v, int))}
        if bad:
            name, value = next(iter(bad.items()))
            raise ValueError(f"ROS parameter ~{name} = {value!r}: expected a "
                             f"{type(getattr(cls, name)).__name__}")
        return replace(cls(), **{k: type(getattr(cls, k))(v) for k, v in values.items()})


@dataclass(frozen=True)
class ArmModel(Spec):
    """The simulated arm and camera driver (ours: an industrial arm's repeatability plus
    a hand-eye calibration error, a RealSense's stream rate)."""

    motion_time_s: float = option(1.0, low=0.0, flag="motion-time")
    """Seconds from a goal to arrival."""
    position_sigma_m: float = option(0.001, low=0.0, flag="position-noise")
    """Pose noise: standard deviation of the landing position per axis, m."""
    rotation_sigma_deg: float = option(0.2, low=0.0, flag="rotation-noise")
    """Pose noise: standard deviation of the landing orientation per axis, degrees."""
    reach_m: float = option(1.6, low=1e-9, flag="reach")
    """Goals farther than this from the base origin are refused (m)."""
    cloud_rate_hz: float = option(5.0, low=1e-9, cli=False)
    """Clouds per second while at rest."""
    tf_rate_hz: float = option(20.0, low=1e-9, cli=False)
    """Transforms per second while moving."""
    late_tf_s: float = option(0.3, low=0.0, cli=False)
    """Delay of the transform under a ``late-tf`` fault."""


@dataclass(frozen=True)
class TrainRequest(Spec):
    """Online SSL-NBV training over the robot (``sslnbv ros-node --train``)."""

    iterations: int | None = option(None, low=1)
    """--train: iterations T."""
    preset: str = "paper"
    """--train: paper, fast or tiny."""
    resume: bool = False
    """--train: continue the run in --out."""
    fold: int = option(1, low=1, cli=False)
    """The scenario's fold whose training plants the run learns on."""
