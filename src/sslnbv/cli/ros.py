"""The ROS commands (docs/robot.md): a simulated robot node and the planner node."""

from __future__ import annotations

from pathlib import Path

import typer

from sslnbv.cli import command

ROS_ARGS_HELP = ("ROS remappings and private parameters, e.g. _arrival_timeout_s:=10 "
                 "/camera/depth/color/points:=/my/points (after --).")


def _scenario(name: str, views_file: Path | None):
    from sslnbv.ros.runtime import ros_available
    from sslnbv.world.scenarios import get_scenario

    ok, why = ros_available()
    if not ok:
        raise OSError(why)

    return get_scenario(name, views_file)


def _plants(text: str | None) -> tuple[str, ...] | None:
    return tuple(t.strip() for t in text.split(",") if t.strip()) or None if text else None


@command
def ros_sim(
    scenario: str = typer.Option("rw", help="Scenario: its candidate views, plant base, "
                                 "camera, depth noise."),
    views_file: Path | None = typer.Option(None, help="Custom candidate set (base frame)."),
    plant: str = typer.Option("RT1", help="The plant standing before a planner asks for "
                              "another one (a built-in id or a mesh file)."),
    theta: float = typer.Option(0.0, help="Its rotation about z, degrees."),
    width: int = typer.Option(0, help="Depth image width in px (0: the scenario's)."),
    height: int = typer.Option(0, help="Depth image height in px (0: the scenario's)."),
    motion_time: float = typer.Option(1.0, help="Seconds from a goal to arrival."),
    position_noise: float = typer.Option(0.001, help="Landing position noise, m (sigma)."),
    rotation_noise: float = typer.Option(0.2, help="Landing rotation noise, deg (sigma)."),
    reach: float = typer.Option(1.6, help="Goals farther from the base are refused (m)."),
    fault: list[str] | None = typer.Option(None, help="KIND:GOAL, e.g. ignore:3; KIND: "
                                           "ignore, unreachable, no-tf, late-tf, "
                                           "wrong-frame. Repeatable."),
    tour: bool = typer.Option(False, help="Visit every candidate once, then exit."),
    seed: int = typer.Option(0, help="Seed of the depth and pose noise."),
    ros_args: list[str] | None = typer.Argument(None, help=ROS_ARGS_HELP),
) -> None:
    """A simulated arm with a depth camera as a ROS node (goals in, clouds and TF out)."""
    from dataclasses import replace

    from sslnbv.ros.sim import ArmModel, Fault, SimWorld, run_sim_node

    scen = _scenario(scenario, views_file)
    camera = replace(scen.camera, width_px=width or scen.camera.width_px,
                     height_px=height or scen.camera.height_px)
    arm = ArmModel(motion_time, position_noise, rotation_noise, reach)
    world = SimWorld(scen, plant, camera, arm, seed, theta)
    run_sim_node(world, faults=tuple(Fault.parse(f) for f in fault or ()), tour=tour,
                 argv=ros_args)


@command
def ros_node(
    planner: str = typer.Option("sslnbv", help="Planner name (as for evaluate)."),
    checkpoint: Path | None = typer.Option(None, help="Checkpoint of pcnbv / sslnbv "
                                           "(with --train: the network to start from)."),
    scenario: str = typer.Option("rw", help="Scenario: processing, cycle length, folds."),
    views_file: Path | None = typer.Option(None, help="Candidate views in the base frame."),
    plants_: str | None = typer.Option(None, "--plants", help="Plants before the robot "
                                       "(default: the scenario's folds)."),
    reps: int = typer.Option(1, help="Cycles per fold."),
    out: Path = typer.Option(..., help="Result (or, with --train, run) directory."),
    seed: int = typer.Option(0, help="Seed of the episodes (as for evaluate)."),
    train: bool = typer.Option(False, help="Train SSL-NBV online on the robot instead."),
    iterations: int | None = typer.Option(None, help="--train: iterations T."),
    preset: str = typer.Option("paper", help="--train: paper, fast or tiny."),
    resume: bool = typer.Option(False, help="--train: continue the run in --out."),
    ros_args: list[str] | None = typer.Argument(None, help=ROS_ARGS_HELP),
) -> None:
    """Reconstruction cycles (or online training) on a robot over ROS; rerun to resume."""
    from sslnbv.progress import console

    scen = _scenario(scenario, views_file)
    if train:
        from sslnbv.ros.node import TrainRequest, run_training

        result = run_training(scen, out, TrainRequest(iterations, preset, resume), seed,
                              checkpoint, _plants(plants_), ros_args)
        console.print(f"sslnbv on the robot: {result['iterations']} iterations, "
                      f"checkpoint {result['checkpoint']}")
        return
    from sslnbv.evaluation.crossval import EvalConfig
    from sslnbv.ros.node import run_cycles

    config = EvalConfig(checkpoint=checkpoint, reps=reps, plants=_plants(plants_), seed=seed)
    summary = run_cycles(scen, planner, out, config, ros_args)
    console.print(f"{planner} on the robot: final R = {summary['final_recon_ratio']:.3f} "
                  f" ->  {out}")
