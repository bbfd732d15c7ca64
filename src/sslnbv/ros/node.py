"""The planner node (``sslnbv ros-node``): reconstruction cycles, or online SSL-NBV
training, against any robot that speaks the topics of :mod:`sslnbv.ros.driver`.

Cycles are those of ``sslnbv evaluate`` with the robot as its sensor: the same episodes
(:func:`~sslnbv.evaluation.harness.plan_episodes`), the same harness, and its journal
``OUT/records.jsonl``, so a node killed mid-cycle continues from its last finished cycle
when run again with the same arguments. Training is ``sslnbv train --sensor`` with its
checkpoints and ``resume``. While cycles run, the node publishes for RViz the fused cloud
P^a (latched ``sensor_msgs/PointCloud2``), the candidate views and the visited ones
(latched ``geometry_msgs/PoseArray``), all in the base frame.

In a scenario whose ground truth is merged from every view (RW), a cycle first visits
every candidate (that is how R is measured there, as in the paper's pre-collected data),
then plans over those captures.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from sslnbv.env.cycle import CycleState, ReconstructionCycle
from sslnbv.evaluation.crossval import EvalConfig, finish_evaluation, prepare_evaluation
from sslnbv.evaluation.harness import run_episode
from sslnbv.geometry.pose import Pose
from sslnbv.planners.base import Planner, PlannerSpec, make_planner
from sslnbv.ray_support import Execution
from sslnbv.ros.convert import fill_cloud, fill_pose, fill_stamp
from sslnbv.ros.driver import SENSOR_SPEC, ensure_node, make_sensor
from sslnbv.ros.params import OPTICAL_IN_BODY, RosParams, TrainRequest
from sslnbv.ros.runtime import require_ros
from sslnbv.world.scenarios import Scenario

log = logging.getLogger("sslnbv.ros.node")

DISPLAY_TOPICS = {"fused": "/sslnbv/fused_cloud", "candidates": "/sslnbv/candidate_views",
                  "visited": "/sslnbv/visited_views"}
"""What the node publishes for RViz (docs/robot.rviz shows them)."""


class Display:
    """Latched publishers of the fused cloud and the candidate and visited views."""

    def __init__(self, rospy: Any, frame: str) -> None:
        from geometry_msgs.msg import Pose as PoseMsg
        from geometry_msgs.msg import PoseArray
        from sensor_msgs.msg import PointCloud2, PointField

        self.rospy, self.frame = rospy, frame
        self._types = {"cloud": PointCloud2, "field": PointField, "array": PoseArray,
                       "pose": PoseMsg}
        self._pub = {k: rospy.Publisher(DISPLAY_TOPICS[k], t, queue_size=1, latch=True)
                     for k, t in (("fused", PointCloud2), ("candidates", PoseArray),
                                  ("visited", PoseArray))}

    def poses(self, key: str, poses: list[Pose]) -> None:
        """Publish camera poses (optical frame) on ``key``'s PoseArray."""
        msg = self._types["array"]()
        msg.header.frame_id = self.frame
        fill_stamp(msg.header.stamp, self.rospy.get_rostime().to_nsec())
        # as the camera's body frame (x forward), so that RViz's arrows look where it looks
        to_body = np.linalg.inv(OPTICAL_IN_BODY.matrix)
        msg.poses = [fill_pose(self._types["pose"](), Pose.from_matrix(p.matrix @ to_body))
                     for p in poses]
        self._pub[key].publish(msg)

    def cloud(self, points: np.ndarray) -> None:
        msg = fill_cloud(self._types["cloud"](), self._types["field"], points, self.frame)
        fill_stamp(msg.header.stamp, self.rospy.get_rostime().to_nsec())
        self._pub["fused"].publish(msg)


class ShownPlanner(Planner):
    """A planner whose every decision is shown (RViz) and logged, one line a view."""

    def __init__(self, inner: Planner, display: Display) -> None:
        self.inner, self.display = inner, display
        self.name, self.move_cost_per_m = inner.name, inner.move_cost_per_m

    def reset(self, cycle: ReconstructionCycle, rng: np.random.Generator) -> None:
        super().reset(cycle, rng)
        self.inner.reset(cycle, rng)
        self.display.poses("candidates", list(cycle.candidates))

    def start_view(self, view: int) -> int:
        return self.inner.start_view(view)

    def select(self, state: CycleState) -> int:
        self.show(state)
        view = self.inner.select(state)
        self.last_gains = self.inner.last_gains
        return view

    def show(self, state: CycleState) -> None:
        """Publish and log the cycle after its latest view."""
        self.display.cloud(state.accumulated)
        self.display.poses("visited", [self.cycle.candidates[v] for v in state.history])
        r = f", R {state.recon_ratio[-1]:.4f}" if state.recon_ratio else ""
        log.info("view %d/%d: candidate %d, IG %.4f%s, %d points", len(state.history),
                 self.cycle.n_views, state.history[-1], state.ig[-1], r,
                 len(state.accumulated))


def start_node(argv: list[str] | None) -> Any:
    """The node ``sslnbv_planner`` (``argv``: ROS remappings and ``_param:=value``), its
    ``sslnbv`` log lines on stderr."""
    return ensure_node("sslnbv_planner", ["sslnbv_planner", *(argv or [])])


def run_cycles(scenario: Scenario, planner: PlannerSpec | str, out_dir: Path,
               config: EvalConfig, argv: list[str] | None = None) -> dict:
    """``config``'s cycles with the robot as sensor, shown in RViz and kept in the journal
    as each ends; ``summary.json`` and the rest as ``sslnbv evaluate`` writes them."""
    require_ros()
    rospy = start_node(argv)
    config = replace(config, sensor=SENSOR_SPEC, execution=Execution(workers=1))
    display = Display(rospy, RosParams.from_server(rospy).base_frame)
    job = prepare_evaluation(scenario, planner, out_dir, config)
    todo = sum(len(b.episodes) for b in job.batches)
    if len(job.journal.done):
        log.info("%s: %d of %d cycles already done, running the other %d", out_dir,
                 len(job.episodes) - todo, len(job.episodes), todo)
    for batch in job.batches:
        shown = ShownPlanner(make_planner(batch.planner, **batch.planner_kwargs), display)
        for episode in batch.episodes:
            log.info("cycle fold %d rep %d: plant %s, start view %d", episode.fold,
                     episode.rep, episode.plant, episode.start_view)
            record = run_episode(batch.factory, episode, shown, batch.stop)
            shown.show(shown.cycle.state)
            job.journal.append(record)
            log.info("cycle fold %d rep %d done: R %s -> %s", episode.fold, episode.rep,
                     record.recon_ratio[0], record.recon_ratio[-1])
    return finish_evaluation(job)


def run_training(scenario: Scenario, planner: PlannerSpec, out_dir: Path, config: EvalConfig,
                 request: TrainRequest, argv: list[str] | None = None) -> dict:
    """Online SSL-NBV training with the robot capturing every view, from ``planner``'s
    checkpoint where it names one, on ``config``'s plants and seed (checkpointed;
    ``request.resume`` continues the run in ``out_dir``)."""
    from sslnbv.learning.config import TrainSpec
    from sslnbv.learning.train import train_method

    require_ros()
    start_node(argv)
    make_sensor(scenario)
    init = Path(planner.checkpoint) if planner.checkpoint is not None else None
    return train_method(TrainSpec("sslnbv", fold=request.fold, iterations=request.iterations,
                                  preset=request.preset, init=init, resume=request.resume,
                                  seed=config.seed, plants=config.plants, sensor=SENSOR_SPEC),
                        scenario, out_dir)
