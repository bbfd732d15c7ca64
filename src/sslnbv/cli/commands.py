"""The commands (docs: the CLI reference). Their options come from the fields of the specs
they take (:func:`~sslnbv.cli.app.command`); each is a library call returning what it
reports."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from sslnbv.bench.measure import Bench, run_bench
from sslnbv.bench.table import render_bench
from sslnbv.cli.app import Report, command
from sslnbv.env.factory import Collect, Scan, collect_plants, scan_lines, scan_result, scan_views
from sslnbv.evaluation.protocol import Comparison, EvalConfig, Ranking, Show
from sslnbv.files import check_folder
from sslnbv.learning.config import ActorConfig, TrainSpec
from sslnbv.planners.base import PlannerSpec
from sslnbv.progress import text_table
from sslnbv.ray_support import Execution
from sslnbv.spec import items
from sslnbv.studies.config import Calibration, DemoConfig, Experiment
from sslnbv.world.plants import list_plants, plants_table
from sslnbv.world.rosbag import BagTopics, bag_to_dataset
from sslnbv.world.scenarios import WorldSpec


@command(calibration=Calibration, json=True)
def plants(calibration: Calibration,
           calibrate: bool = typer.Option(False, help="Measure planner difficulty on S1.")
           ) -> Report:
    """List the built-in plant models (T1-T10 tomato, RT1-RT3, P1-P3 pepper)."""
    from sslnbv.studies.calibration import calibrate_plants, calibration_table

    rows = list_plants()
    if not calibrate:
        return Report({"plants": rows}, plants_table(rows))
    report = calibrate_plants(calibration)
    return Report({"plants": rows, "calibration": report}, plants_table(rows),
                  calibration_table(report))


@command(world=WorldSpec, scan=Scan, json=True)
def scan(world: WorldSpec, scan: Scan,
         out: Path | None = typer.Option(None, help="Write the fused cloud to this PLY.")
         ) -> Report:
    """Simulate the camera (or drive the --sensor) at candidate views and fuse the clouds."""
    state = scan_views(world.build(), scan, out)
    return Report(scan_result(state), *scan_lines(state))


@command(world=WorldSpec, collect=Collect)
def collect(world: WorldSpec, collect: Collect,
            out: Path = typer.Option(..., help="Dataset directory to write.")) -> Report:
    """Write a pre-collected dataset: every candidate view of every plant pose."""
    n = collect_plants(world.build(), collect, out)
    return Report(n, f"dataset written to {out} ({n} plant poses)")


@command(world=WorldSpec, planner=PlannerSpec, config=EvalConfig, json=True)
def evaluate(world: WorldSpec, planner: PlannerSpec, config: EvalConfig,
             out: Path = typer.Option(..., help="Result directory."),
             compare: str | None = typer.Option(None, help="Result dirs to plot with it.")
             ) -> Report:
    """Reconstruction cycles with one planner over the K-fold test sets; a rerun into
    --out runs only the cycles not finished yet."""
    from sslnbv.evaluation.crossval import run_evaluation
    from sslnbv.evaluation.stats import summary_line

    others = [Path(d) for d in items(compare or "")]
    summary = run_evaluation(world.build(), planner, check_folder(out), config, others)
    return Report(summary, f"{planner.name}: {summary_line(summary)}  ->  {out}")


@command(json=True)
def models() -> Report:
    """The trained networks shipped with the package; pass a name as --checkpoint."""
    from sslnbv.learning.pretrained import model_card, model_row, pretrained_names

    cards = [model_card(n) for n in pretrained_names()]
    return Report({"models": cards}, text_table(
        "Shipped networks (--checkpoint NAME; --json: every field)",
        ("name", "label", "updates", "test plants", "AUC"), [model_row(c) for c in cards]))


@command(comparison=Comparison, hide=("against",))
def plot(comparison: Comparison, out: Path = typer.Option(Path("recon_ratio.png")),
         title: str | None = typer.Option(None, help="Figure title."),
         distance: bool = typer.Option(False, help="Also R against the camera's travel.")
         ) -> Report:
    """Plot several planners' reconstruction curves with CI bands in one figure (Fig. 7)."""
    from sslnbv.evaluation.compare import compare_results, plot_comparison

    plot_comparison(compare_results(comparison), comparison.dirs[0], out, title, distance,
                    comparison.column)
    return Report(str(out), f"figure written to {out}")


@command(comparison=Comparison)
def compare(comparison: Comparison,
            out: Path | None = typer.Option(None, help="Also write the table here (.md).")
            ) -> Report:
    """One table of several planners with paired differences and p-values (t-test)."""
    from sslnbv.evaluation.compare import comparison_table

    table = comparison_table(comparison)
    if out is not None:
        out.write_text(table)
    return Report(table, table)


@command(world=WorldSpec, ranking=Ranking, json=True)
def ranking(world: WorldSpec, ranking: Ranking,
            out: Path | None = typer.Option(None, help="Also write ranking.json/.md here.")
            ) -> Report:
    """How well each planner's scores rank the views against their true new points."""
    from sslnbv.evaluation.ranking import ranking_quality, write_ranking

    if out is not None:
        out.mkdir(parents=True, exist_ok=True)  # a folder it cannot write fails first
    result = ranking_quality(world.build(), ranking)
    return Report(result, write_ranking(result, out))


@command(world=WorldSpec, job=TrainSpec, actors=ActorConfig, defaults={"actors": 0},
         hide=("workers",), json=True)
def train(world: WorldSpec, job: TrainSpec, actors: ActorConfig,
          out: Path = typer.Option(..., help="Run directory: checkpoint.pt, metrics.csv.")
          ) -> Report:
    """Train SSL-NBV online or PC-NBV offline on a fold's training plants."""
    from sslnbv.learning.train import train_line, train_method

    result = train_method(job, world.build(), out, actors)
    return Report(result, train_line(result))


@command(json=True)
def average(checkpoints: list[Path] = typer.Argument(..., help="One run's snapshots, oldest "
                                                     "first."),
            out: Path = typer.Option(..., help="Checkpoint file to write.")) -> Report:
    """Average a run's snapshots into one network (SWA); BatchNorm measured again."""
    from sslnbv.learning.averaging import average_checkpoints, averaged_line

    result = average_checkpoints(list(checkpoints), out)
    return Report(result, averaged_line(result))


@command(experiment=Experiment)
def experiment(experiment: Experiment,
               out: Path = typer.Option(..., help="Experiment directory; ends in report.md.")
               ) -> Report:
    """Run a whole experiment of the paper: training, every planner, report.md; a rerun
    into --out resumes from what it holds."""
    from sslnbv.studies.experiment import run_experiment

    report = run_experiment(experiment, check_folder(out))
    return Report(str(report), f"report written to {report}")


@command(execution=Execution, json=True)
def sweep(execution: Execution,
          spec: Path = typer.Argument(..., help="The grid: a TOML file (docs: scale.md)."),
          out: Path = typer.Option(..., help="Sweep directory; ends in sweep.md, .json.")
          ) -> Report:
    """Train and evaluate a grid of (scenario, method, label, preset, seed): one table with
    paired tests against the spec's baseline; a rerun into --out resumes."""
    from sslnbv.studies.sweep import read_spec, run_sweep

    table = run_sweep(read_spec(spec), check_folder(out), execution)
    rows = json.loads((table.parent / "sweep.json").read_text())
    return Report({"table": str(table), "rows": rows}, table.read_text(),
                  f"table written to {table}")


@command(demo=DemoConfig)
def demo(demo: DemoConfig,
         out: Path = typer.Option(Path("demo-out"), help="Where the report goes.")) -> Report:
    """The shipped SSL-NBV network against the classic planners on unseen tomatoes, online
    fine-tuning on peppers, pictures of a scan: report.md in a few minutes."""
    from sslnbv.studies.demo import run_demo

    report = run_demo(check_folder(out), demo)
    return Report(str(report), report.read_text(), f"report written to {report}")


@command(bench=Bench, json=True)
def bench(bench: Bench) -> Report:
    """The speed table: IG prediction per planner, capture, novelty, an iteration, a
    training step, against this machine's GEMM rate (Table 1)."""
    result = run_bench(bench)
    return Report(result, *render_bench(result))


@command(world=WorldSpec, topics=BagTopics, defaults={"scenario": "rw"})
def import_bag(world: WorldSpec, topics: BagTopics,
               bag: Path = typer.Argument(..., help="A ROS 1 .bag or a ROS 2 bag folder."),
               out: Path = typer.Option(..., help="Dataset directory to write.")) -> Report:
    """Import a ROS bag (PointCloud2 or depth + CameraInfo, /tf, /tf_static) as a dataset;
    --scenario's filters are applied (default here: rw) and --views-file is in --frame."""
    scen = world.build()
    matched = bag_to_dataset(bag, out, scen, topics)
    missing = sorted(set(range(scen.n_candidates)) - set(matched))
    return Report(matched, f"dataset written to {out}: {len(matched)} of {scen.n_candidates} "
                  f"views" + (f"; no capture for views {missing}" if missing else ""))


@command(world=WorldSpec, planner=PlannerSpec, show=Show, defaults={"name": "random"},
         hide=("votes", "mirror", "move_cost_per_m"), json=True)
def show(world: WorldSpec, planner: PlannerSpec, show: Show,
         out: Path = typer.Option(..., help="Folder for the PNGs and show.json.")) -> Report:
    """Run one reconstruction cycle and draw it: the plant, the candidate views and the
    planner's scores, the cloud after each view, R per view."""
    from sslnbv.evaluation.show import show_cycle, show_lines

    result = show_cycle(world.build(), show, planner.name, out,
                        Path(planner.checkpoint) if planner.checkpoint else None)
    return Report(result, *show_lines(result, out))
