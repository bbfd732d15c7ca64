"""A simulated arm with a depth camera as a ROS 1 node (``sslnbv ros-sim``).

On the wire it is a robot and a RealSense driver: it takes ``geometry_msgs/PoseStamped``
goals of the optical frame in ``base_frame``, moves there in ``motion_time_s`` (landing
off the goal by the arm's pose noise, the moving transform on ``/tf``), answers
``std_msgs/Bool`` (False for a goal out of reach), then streams ``sensor_msgs/PointCloud2``
(float32 x, y, z, unorganised) in ``camera_depth_optical_frame`` with ``/tf``
``base_link -> tool0`` at each cloud's stamp; ``/tf_static`` holds the hand-eye transform
``tool0 -> camera_link`` and the camera's ``camera_link -> camera_depth_frame ->
camera_depth_optical_frame``. A new goal preempts the one in progress, as MoveIt does.

The scene is the scenario's simulator (ray casting and the depth noise model). Noise is
drawn once per arrival (a camera at rest: the frames streamed until the next goal repeat
that capture with new stamps), and a cycle's plant, placement and noise generator come
on the cycle topic (:class:`~sslnbv.ros.params.RosParams`), so a cycle over ROS sees the
very clouds of the same cycle run in-process. Faults can be injected by goal number
(:class:`Fault`), to rehearse what a real robot does.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from sslnbv.env.factory import load_plant_model
from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.geometry.pose import Pose
from sslnbv.ros.convert import fill_cloud, fill_stamp, fill_transform
from sslnbv.ros.params import OPTICAL_IN_BODY, ArmModel, RosParams
from sslnbv.spec import Spec, option
from sslnbv.world.scenarios import Scenario
from sslnbv.world.sensor import DepthCamera, RaycastScene, place_mesh

log = logging.getLogger(__name__)

HAND_EYE = Pose(np.array([0.0, 0.0, 0.05]), np.array([0.0, -np.sqrt(0.5), 0.0, np.sqrt(0.5)]))
"""``camera_link`` in ``tool0``: 5 cm out along the flange, looking along its axis."""
FAULTS = ("ignore", "unreachable", "no-tf", "late-tf", "wrong-frame")
"""What can go wrong at a goal: never answered, refused, clouds without a transform, the
transform ``late_tf_s`` after its cloud, clouds in ``camera_link`` instead of the optical
frame."""
TOUR_WAIT_S = 30.0
"""How long `--tour` waits for a subscriber to clouds (a recorder) before it gives up."""


@dataclass(frozen=True)
class Fault:
    """A fault at one goal (counted from 1 over the node's life)."""

    kind: str
    goal: int

    @classmethod
    def parse(cls, text: str) -> Fault:
        """``KIND:GOAL``, e.g. ``ignore:3``."""
        kind, _, number = text.partition(":")
        if kind not in FAULTS or not number.isdigit() or int(number) < 1:
            raise ValueError(f"fault {text!r}: expected KIND:GOAL with KIND one of "
                             f"{', '.join(FAULTS)} and GOAL a goal number from 1")
        return cls(kind, int(number))


@dataclass
class SimWorld:
    """The scene in front of the simulated camera (no ROS): a plant at a placement, the
    camera, and the generators of the depth noise and of the arm's landing."""

    scenario: Scenario
    plant: str
    camera: CameraIntrinsics
    arm: ArmModel
    seed: int = 0
    theta_deg: float = 0.0
    rng: np.random.Generator = field(init=False)
    _arm_rng: np.random.Generator = field(init=False)
    scene: RaycastScene = field(init=False)

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        self._arm_rng = np.random.default_rng([self.seed, 1])
        self.depth = DepthCamera(self.camera, self.scenario.processing, self.scenario.noise)
        self.place(self.plant, tuple(self.scenario.plant_base_m), self.theta_deg)

    def place(self, plant: str, offset_m: tuple[float, ...], theta_deg: float,
              rng_state: dict | None = None) -> None:
        """Stand ``plant`` (kept where it cannot be loaded) at a placement; a generator
        state (numpy's ``bit_generator.state``) replaces the noise generator."""
        try:
            mesh = load_plant_model(plant)
        except (ValueError, KeyError, OSError) as err:
            log.warning("cannot stand plant %r (%s): keeping %s", plant, err, self.plant)
            mesh = load_plant_model(self.plant)
        else:
            self.plant = plant
        self.scene = RaycastScene(place_mesh(mesh, offset_m, theta_deg), mesh.triangles)
        if rng_state is not None:
            bits = getattr(np.random, rng_state["bit_generator"])()
            bits.state = rng_state
            self.rng = np.random.Generator(bits)

    def land(self, goal: Pose) -> Pose | None:
        """Where the camera lands for ``goal``, or None out of reach."""
        if np.linalg.norm(goal.position_m) > self.arm.reach_m:
            return None
        a = self.arm
        if a.position_sigma_m == 0 and a.rotation_sigma_deg == 0:
            return goal
        dp = self._arm_rng.normal(0.0, a.position_sigma_m, 3)
        dr = Rotation.from_rotvec(np.radians(self._arm_rng.normal(0.0, a.rotation_sigma_deg, 3)))
        q = (dr * Rotation.from_quat(goal.quaternion_xyzw)).as_quat()
        return Pose(goal.position_m + dp, q)

    def capture(self, pose: Pose) -> np.ndarray:
        """Camera-frame points of one noisy depth frame at ``pose`` (raw: the filters are
        the planner's)."""
        return self.depth.frame(self.scene, pose, self.rng).camera_points()


def flange_pose(camera: Pose) -> Pose:
    """``tool0`` in the base for the optical frame at ``camera``."""
    chain = HAND_EYE.matrix @ OPTICAL_IN_BODY.matrix  # camera_link = camera_depth_frame
    return Pose.from_matrix(camera.matrix @ np.linalg.inv(chain))


class SimRobotNode:
    """The ROS side of :class:`SimWorld` (see the module doc). One thread serves goals
    and cycles in the order they came and streams clouds at rest."""

    def __init__(self, world: SimWorld, params: RosParams, faults: tuple[Fault, ...] = ()
                 ) -> None:
        from sslnbv.ros.runtime import import_rospy

        rospy = import_rospy()
        import tf2_ros
        from geometry_msgs.msg import PoseStamped, TransformStamped
        from sensor_msgs.msg import PointCloud2, PointField
        from std_msgs.msg import Bool, String

        self.rospy, self.world, self.p = rospy, world, params
        self.faults = {f.goal: f.kind for f in faults}
        self._types = {"cloud": PointCloud2, "field": PointField, "tf": TransformStamped,
                       "bool": Bool, "string": String}
        self._inbox: queue.Queue[tuple[str, Any]] = queue.Queue()
        self._tf = tf2_ros.TransformBroadcaster()
        self._static = tf2_ros.StaticTransformBroadcaster()
        self._cloud = rospy.Publisher(params.cloud_topic, PointCloud2, queue_size=2)
        self._arrived = rospy.Publisher(params.arrived_topic, Bool, queue_size=2)
        self._placed = rospy.Publisher(params.placed_topic, String, queue_size=2, latch=True)
        rospy.Subscriber(params.goal_topic, PoseStamped,
                         lambda m: self._inbox.put(("goal", m)), queue_size=10)
        rospy.Subscriber(params.cycle_topic, String,
                         lambda m: self._inbox.put(("cycle", m)), queue_size=10)
        self.goals = 0
        self.pose = world.scenario.candidates()[0]
        self._points: np.ndarray | None = None
        self._fault: str | None = None
        self._publish_static()
        self._send_tf(self.pose, self._now())

    def _now(self) -> int:
        return int(self.rospy.get_rostime().to_nsec())

    def _publish_static(self) -> None:
        p, t = self.p, self._types["tf"]
        now = self._now()
        self._static.sendTransform([
            fill_transform(t(), HAND_EYE, p.tool_frame, p.camera_link, now),
            fill_transform(t(), Pose(np.zeros(3), np.array([0.0, 0, 0, 1])), p.camera_link,
                           p.depth_frame,
                           now),
            fill_transform(t(), OPTICAL_IN_BODY, p.depth_frame, p.cloud_frame, now)])

    def _send_tf(self, camera: Pose, ns: int) -> None:
        self._tf.sendTransform(fill_transform(self._types["tf"](), flange_pose(camera),
                                              self.p.base_frame, self.p.tool_frame, ns))

    # -- the loop -------------------------------------------------------------------------
    def spin(self, tour: bool = False) -> None:
        """Serve until shutdown; with ``tour``, visit every candidate once and return."""
        if tour:
            self._tour()
            return
        next_cloud = 0.0
        while not self.rospy.is_shutdown():
            try:
                kind, msg = self._inbox.get(timeout=0.01)
            except queue.Empty:
                if self._points is not None and time.monotonic() >= next_cloud:
                    self._publish_cloud()
                    next_cloud = time.monotonic() + 1.0 / self.world.arm.cloud_rate_hz
                continue
            if kind == "cycle":
                self._on_cycle(msg)
            else:
                self._on_goal(msg)
                next_cloud = time.monotonic() + 1.0 / self.world.arm.cloud_rate_hz

    def _tour(self) -> None:
        """Each candidate once, one cloud each, after a subscriber to clouds appeared."""
        deadline = time.monotonic() + TOUR_WAIT_S
        while self._cloud.get_num_connections() == 0:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no subscriber to {self._cloud.resolved_name} within "
                                   f"{TOUR_WAIT_S:.0f} s: start the recorder (`rosbag record "
                                   "...`) before `ros-sim --tour`")
            time.sleep(0.05)
        time.sleep(0.5)  # let the recorder subscribe to /tf and /tf_static as well
        for k, pose in enumerate(self.world.scenario.candidates()):
            self._reach(pose, k + 1)
            self._publish_cloud()
            time.sleep(0.05)
        time.sleep(0.5)

    def _on_cycle(self, msg: Any) -> None:
        try:
            body = json.loads(msg.data)
            offset = tuple(body.get("offset_m", self.world.scenario.plant_base_m))
            self.world.place(str(body["plant"]), offset, float(body.get("theta_deg", 0.0)),
                             body.get("rng"))
        except (ValueError, KeyError, TypeError) as err:
            log.warning("a cycle message I cannot read (%s): %r", err, msg.data[:200])
            return
        self._points = None  # the scene changed under the camera
        log.info("cycle %s: plant %s at %s, theta %.0f deg", body.get("id"),
                 self.world.plant, offset, body.get("theta_deg", 0.0))
        self._placed.publish(self._types["string"](data=str(body.get("id"))))

    def _on_goal(self, msg: Any) -> None:
        from sslnbv.ros.convert import msg_pose

        self.goals += 1
        frame = msg.header.frame_id.lstrip("/")
        goal = msg_pose(msg.pose)
        if frame != self.p.base_frame:
            log.warning("goal %d in frame %r, not %r: refused", self.goals, frame,
                        self.p.base_frame)
            self._arrived.publish(self._types["bool"](data=False))
            return
        fault = self.faults.get(self.goals)
        if fault == "ignore":
            log.warning("goal %d: ignored (fault)", self.goals)
            return
        self._reach(goal, self.goals, refuse=fault == "unreachable")

    def _reach(self, goal: Pose, number: int, refuse: bool = False) -> None:
        landed = None if refuse else self.world.land(goal)
        if landed is None:
            log.warning("goal %d out of reach: refused", number)
            self._arrived.publish(self._types["bool"](data=False))
            return
        self._fault = self.faults.get(number)
        if not self._move(landed):
            return  # preempted by a newer goal
        self.pose = landed
        self._points = self.world.capture(landed)
        if self._fault not in ("no-tf", "late-tf"):
            self._send_tf(landed, self._now())
        self._arrived.publish(self._types["bool"](data=True))
        self._publish_cloud()

    def _move(self, target: Pose) -> bool:
        """Sweep the transform from the current pose to ``target``; False where a new
        goal came meanwhile."""
        self._points = None
        duration = self.world.arm.motion_time_s
        if duration <= 0:
            return True
        key = Rotation.from_quat([self.pose.quaternion_xyzw, target.quaternion_xyzw])
        slerp = Slerp([0.0, 1.0], key)
        start = time.monotonic()
        while (s := (time.monotonic() - start) / duration) < 1.0:
            if not self._inbox.empty() or self.rospy.is_shutdown():
                return False
            pos = (1 - s) * self.pose.position_m + s * target.position_m
            if self._fault != "no-tf":
                self._send_tf(Pose(pos, slerp([s]).as_quat()[0]), self._now())
            time.sleep(1.0 / self.world.arm.tf_rate_hz)
        return True

    def _publish_cloud(self) -> None:
        if self._points is None:
            return
        ns = self._now()
        frame = self.p.camera_link if self._fault == "wrong-frame" else self.p.cloud_frame
        if self._fault == "late-tf":
            pose = self.pose
            threading.Timer(self.world.arm.late_tf_s, self._send_tf, (pose, ns)).start()
        elif self._fault != "no-tf":
            self._send_tf(self.pose, ns)
        msg = fill_cloud(self._types["cloud"](), self._types["field"], self._points, frame)
        fill_stamp(msg.header.stamp, ns)
        self._cloud.publish(msg)


def run_sim_node(world: SimWorld, params: RosParams | None = None,
                 faults: tuple[Fault, ...] = (), tour: bool = False,
                 argv: list[str] | None = None) -> None:
    """Start the node ``sslnbv_sim_robot`` and serve (see :class:`SimRobotNode`);
    ``params`` default to the node's private ROS parameters."""
    from sslnbv.ros.driver import ensure_node

    rospy = ensure_node("sslnbv_sim_robot", ["sslnbv_sim_robot", *(argv or [])])
    node = SimRobotNode(world, params or RosParams.from_server(rospy), faults)
    log.info("simulated robot: plant %s, %d candidate views in %s, camera %dx%d",
             world.plant, world.scenario.n_candidates, node.p.base_frame,
             world.camera.width_px, world.camera.height_px)
    try:
        node.spin(tour)
    except KeyboardInterrupt:
        pass
    finally:
        rospy.signal_shutdown("done")


@dataclass(frozen=True)
class SimScene(Spec):
    """What the camera of :func:`simulated_robot` meets (``sslnbv ros-sim``)."""

    plant: str = "RT1"
    """The plant standing before a planner asks for another (a built-in id or a mesh)."""
    theta_deg: float = option(0.0, flag="theta")
    """Its rotation about z, degrees."""
    width_px: int = option(0, low=0, flag="width")
    """Depth image width, px (0: the scenario's)."""
    height_px: int = option(0, low=0, flag="height")
    """Its height, px (0: the scenario's)."""
    fault: tuple[str, ...] = option((), multiple=True)
    """KIND:GOAL, e.g. ignore:3 (ignore, unreachable, no-tf, late-tf, wrong-frame);
    repeatable."""
    tour: bool = False
    """Visit every candidate once, then exit."""
    seed: int = option(0, low=0)
    """Seed of the depth and pose noise."""


def simulated_robot(scenario: Scenario, arm: ArmModel, scene: SimScene = SimScene(),
                    argv: list[str] | None = None) -> None:
    """``sslnbv ros-sim``: serve ``scene`` before ``scenario``'s camera on an ``arm``."""
    from dataclasses import replace

    from sslnbv.ros.runtime import require_ros

    require_ros()
    camera = replace(scenario.camera, width_px=scene.width_px or scenario.camera.width_px,
                     height_px=scene.height_px or scenario.camera.height_px)
    world = SimWorld(scenario, scene.plant, camera, arm, scene.seed, scene.theta_deg)
    run_sim_node(world, faults=tuple(Fault.parse(f) for f in scene.fault), tour=scene.tour,
                 argv=argv)
