"""The ROS commands (docs: robot.md): a simulated robot node and the planner node."""

from __future__ import annotations

from pathlib import Path

import typer

from sslnbv.cli.app import Report, command
from sslnbv.evaluation.protocol import EvalConfig
from sslnbv.planners.base import PlannerSpec
from sslnbv.ros.params import ArmModel, TrainRequest
from sslnbv.ros.sim import SimScene, simulated_robot
from sslnbv.world.scenarios import WorldSpec

ROS_ARGS = typer.Argument(None, help="ROS remappings and private parameters, e.g. "
                          "_arrival_timeout_s:=10 /camera/depth/color/points:=/my/points.")
RW = {"scenario": "rw"}


@command(world=WorldSpec, arm=ArmModel, scene=SimScene, defaults=RW)
def ros_sim(world: WorldSpec, arm: ArmModel, scene: SimScene,
            ros_args: list[str] | None = ROS_ARGS) -> Report:
    """A simulated arm with a depth camera as a ROS node (goals in, clouds and TF out)."""
    simulated_robot(world.build(), arm, scene, ros_args)
    return Report(None)


@command(world=WorldSpec, planner=PlannerSpec, config=EvalConfig, request=TrainRequest,
         defaults={**RW, "name": "sslnbv", "reps": 1},
         hide=("sensor", "dataset", "backend", "workers", "ray_address"))
def ros_node(world: WorldSpec, planner: PlannerSpec, config: EvalConfig, request: TrainRequest,
             out: Path = typer.Option(..., help="Result (with --train: run) directory."),
             train: bool = typer.Option(False, help="Train SSL-NBV online on the robot "
                                        "instead, from --checkpoint where given."),
             ros_args: list[str] | None = ROS_ARGS) -> Report:
    """Reconstruction cycles (or online training) on a robot over ROS; rerun to resume."""
    from sslnbv.ros.node import run_cycles, run_training

    if train:
        r = run_training(world.build(), planner, out, config, request, ros_args)
        return Report(r, f"sslnbv on the robot: {r['iterations']} iterations, checkpoint "
                      f"{r['checkpoint']}")
    summary = run_cycles(world.build(), planner, out, config, ros_args)
    return Report(summary, f"{planner.name} on the robot: final R = "
                  f"{summary['final_recon_ratio']:.3f}  ->  {out}")
