"""The ROS commands (docs: robot.md): a simulated robot node and the planner node."""

from __future__ import annotations

from pathlib import Path

import typer

from sslnbv.cli.app import command
from sslnbv.cli.specs import with_specs
from sslnbv.evaluation.protocol import EvalConfig
from sslnbv.planners.base import PlannerSpec
from sslnbv.progress import console
from sslnbv.ros.params import ArmModel
from sslnbv.world.scenarios import WorldSpec

ROS_ARGS = typer.Argument(None, help="ROS remappings and private parameters, e.g. "
                          "_arrival_timeout_s:=10 /camera/depth/color/points:=/my/points.")
RW = {"scenario": "rw"}


@command
@with_specs(world=WorldSpec, arm=ArmModel, defaults=RW)
def ros_sim(world: WorldSpec, arm: ArmModel,
            plant: str = typer.Option("RT1", help="The plant standing before a planner "
                                      "asks for another (a built-in id or a mesh)."),
            theta: float = typer.Option(0.0, help="Its rotation about z, degrees."),
            width: int = typer.Option(0, help="Depth image width, px (0: the scenario's)."),
            height: int = typer.Option(0, help="Its height, px (0: the scenario's)."),
            fault: list[str] | None = typer.Option(None, help="KIND:GOAL, e.g. ignore:3 "
                                                   "(ignore, unreachable, no-tf, late-tf, "
                                                   "wrong-frame); repeatable."),
            tour: bool = typer.Option(False, help="Visit every candidate once, then exit."),
            seed: int = typer.Option(0, help="Seed of the depth and pose noise."),
            ros_args: list[str] | None = ROS_ARGS) -> None:
    """A simulated arm with a depth camera as a ROS node (goals in, clouds and TF out)."""
    from sslnbv.ros.sim import simulated_robot

    simulated_robot(world.build(), plant, arm, (width, height), seed, theta,
                    tuple(fault or ()), tour, ros_args)


@command
@with_specs(world=WorldSpec, planner=PlannerSpec, config=EvalConfig,
            defaults={**RW, "name": "sslnbv", "reps": 1},
            hide=("sensor", "dataset", "backend", "workers", "ray_address"))
def ros_node(world: WorldSpec, planner: PlannerSpec, config: EvalConfig,
             out: Path = typer.Option(..., help="Result (with --train: run) directory."),
             train: bool = typer.Option(False, help="Train SSL-NBV online on the robot "
                                        "instead, from --checkpoint where given."),
             iterations: int | None = typer.Option(None, help="--train: iterations T."),
             preset: str = typer.Option("paper", help="--train: paper, fast or tiny."),
             resume: bool = typer.Option(False, help="--train: continue the run in --out."),
             ros_args: list[str] | None = ROS_ARGS) -> None:
    """Reconstruction cycles (or online training) on a robot over ROS; rerun to resume."""
    from sslnbv.ros.node import TrainRequest, run_cycles, run_training

    if train:
        result = run_training(world.build(), out, TrainRequest(iterations, preset, resume),
                              config.seed, planner.checkpoint, config.plants, ros_args)
        console.print(f"sslnbv on the robot: {result['iterations']} iterations, "
                      f"checkpoint {result['checkpoint']}")
        return
    summary = run_cycles(world.build(), planner, out, config, ros_args)
    console.print(f"{planner.name} on the robot: final R = "
                  f"{summary['final_recon_ratio']:.3f}  ->  {out}")
