"""The commands (docs: the CLI reference). Their options come from the fields of the specs
they take (:mod:`sslnbv.cli.specs`); each command is a library call and its report."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from sslnbv.cli.app import command, output
from sslnbv.cli.specs import with_specs
from sslnbv.env.factory import Scan
from sslnbv.evaluation.protocol import EvalConfig
from sslnbv.learning.config import ActorConfig, TrainSpec
from sslnbv.planners.base import PlannerSpec
from sslnbv.progress import console, print_table
from sslnbv.ray_support import Execution
from sslnbv.spec import ints, items
from sslnbv.world.rosbag import BagTopics
from sslnbv.world.scenarios import WorldSpec

JSON = typer.Option(False, "--json", help="Print one JSON object on stdout.")
UNITS = typer.Option(None, help="m or mm, where a mesh file does not say.")
SEED = typer.Option(0, min=0, help="Seed of the run.")
WORKERS = typer.Option(0, min=0, help="Worker processes (0: all cores).")
NAMES = typer.Option(None, help="A name per directory: --names ours,random, or once per "
                     "directory (--names 'ours, SWA' --names random).")
FOLDS = typer.Option(None, help="Only these folds' cycles, e.g. 1 or 1,3.")
COLUMN = typer.Option("recon_ratio", help="The runs.csv curve, e.g. recon_ratio_fruit.")
RESULTS = typer.Argument(..., help="Result directories of `sslnbv evaluate`; one with "
                         "{fold} in it, e.g. 'runs/f{fold}-sslnbv', stands for one per fold.")


@command
def plants(json_out: bool = JSON, seed: int = SEED, workers: int = WORKERS,
           calibrate: bool = typer.Option(False, help="Measure planner difficulty on S1."),
           reps: int = typer.Option(20, min=1, help="Cycles per class (--calibrate).")) -> None:
    """List the built-in plant models (T1-T10 tomato, RT1-RT3, P1-P3 pepper)."""
    from sslnbv.studies.calibration import calibrate_plants, calibration_table
    from sslnbv.world.plants import list_plants

    rows = list_plants()
    report = calibrate_plants(reps, seed, workers or None) if calibrate else None
    if json_out:
        return output({"plants": rows, **({"calibration": report} if report else {})}, True)
    print_table("Built-in plants", ("id", "species", "class", "height_m", "triangles"),
                [(r["id"], r["species"], r["class"], f"{r['height_m']:.3f}",
                  str(r["triangles"])) for r in rows])
    if report:
        console.print(calibration_table(report))


@command
@with_specs(world=WorldSpec, scan=Scan)
def scan(world: WorldSpec, scan: Scan, json_out: bool = JSON,
         out: Path | None = typer.Option(None, help="Write the fused cloud to this PLY.")) -> None:
    """Simulate the camera (or drive the --sensor) at candidate views and fuse the clouds."""
    from sslnbv.env.factory import scan_views
    from sslnbv.geometry.cloud import write_ply

    if out is not None and out.is_dir():
        raise IsADirectoryError(f"--out {out} is a folder; give a PLY file name")
    state = scan_views(world.build(), scan)
    if out is not None:
        write_ply(out, state.accumulated)
    r = state.recon_ratio
    output({"points": len(state.accumulated), "ig": [round(g, 6) for g in state.ig],
            "recon_ratio": [round(x, 6) for x in r]}, json_out,
           *(f"view {v:3d}: IG {state.ig[i]:.4f}" + (f"   R {r[i]:.4f}" if r else "")
             for i, v in enumerate(scan.views)), f"fused cloud: {len(state.accumulated)} points")


@command
@with_specs(world=WorldSpec)
def collect(world: WorldSpec, seed: int = SEED, units: str | None = UNITS,
            plants_: str = typer.Option(..., "--plants", help="Plants, e.g. T1,T2 or meshes."),
            out: Path = typer.Option(..., help="Dataset directory to write."),
            poses: int = typer.Option(4, min=1, help="Random plant poses per plant.")) -> None:
    """Write a pre-collected dataset: every candidate view of every plant pose."""
    from sslnbv.env.factory import collect_plants

    n = collect_plants(world.build(), items(plants_), out, poses, seed, units)
    console.print(f"dataset written to {out} ({n} plant poses)")


@command
@with_specs(world=WorldSpec, planner=PlannerSpec, config=EvalConfig)
def evaluate(world: WorldSpec, planner: PlannerSpec, config: EvalConfig, json_out: bool = JSON,
             out: Path = typer.Option(..., help="Result directory."),
             compare: str | None = typer.Option(None, help="Result dirs to plot with it.")
             ) -> None:
    """Reconstruction cycles with one planner over the K-fold test sets; a rerun into
    --out runs only the cycles not finished yet."""
    from sslnbv.evaluation.crossval import run_evaluation
    from sslnbv.evaluation.stats import summary_line
    from sslnbv.files import check_folder

    others = [Path(d) for d in items(compare or "")]
    summary = run_evaluation(world.build(), planner, check_folder(out), config, others)
    output(summary, json_out, f"{planner.name}: {summary_line(summary)}  ->  {out}")


@command
def models(json_out: bool = JSON) -> None:
    """The trained networks shipped with the package; pass a name as --checkpoint."""
    from sslnbv.learning.pretrained import model_card, model_row, pretrained_names

    cards = [model_card(n) for n in pretrained_names()]
    if json_out:
        return output({"models": cards}, True)
    print_table("Shipped networks (--checkpoint NAME; --json: every field)",
                ("name", "label", "updates", "test plants", "AUC"), [model_row(c) for c in cards])


def _rows(dirs: list[Path], names: list[str] | None, folds: str | None, against: int = 0,
          column: str = "recon_ratio") -> list[dict]:
    """``comparison_rows``; --names is one text split on commas, or one per directory."""
    from sslnbv.evaluation.compare import comparison_rows

    labels = list(items(names[0])) if names and len(names) == 1 and len(dirs) > 1 else names
    if labels and len(labels) != len(dirs):
        raise ValueError(f"--names gives {len(labels)} names for {len(dirs)} directories")
    return comparison_rows(dirs, labels, against, list(ints(folds or "")) or None, column)


@command
def plot(dirs: list[Path] = RESULTS, out: Path = typer.Option(Path("recon_ratio.png")),
         names: list[str] | None = NAMES, folds: str | None = FOLDS, column: str = COLUMN,
         title: str | None = typer.Option(None, help="Figure title."),
         distance: bool = typer.Option(False, help="Also R against the camera's travel.")
         ) -> None:
    """Plot several planners' reconstruction curves with CI bands in one figure (Fig. 7)."""
    from sslnbv.evaluation.compare import plot_comparison

    plot_comparison(_rows(dirs, names, folds, column=column), dirs[0], out, title, distance,
                    column)
    console.print(f"figure written to {out}")


@command
def compare(dirs: list[Path] = RESULTS, names: list[str] | None = NAMES,
            folds: str | None = FOLDS, column: str = COLUMN,
            against: int = typer.Option(0, help="Index of the directory tested against."),
            out: Path | None = typer.Option(None, help="Also write the table here (.md).")
            ) -> None:
    """One table of several planners with paired differences and p-values (t-test)."""
    from sslnbv.evaluation.compare import comparison_markdown

    if not 0 <= against < len(dirs):
        raise ValueError(f"--against must index one of the {len(dirs)} directories")
    rows = _rows(dirs, names, folds, against, column)
    table = comparison_markdown(rows, rows[against]["name"],
                                "R" if column == "recon_ratio" else column)
    if out is not None:
        out.write_text(table)
    console.print(table)


@command
@with_specs(world=WorldSpec)
def ranking(world: WorldSpec, seed: int = SEED, json_out: bool = JSON,
            planners: str = typer.Option(..., help="Planners that score views, e.g. "
                                         "voxel,sslnbv@s1-fold1 (NAME@CHECKPOINT)."),
            fold: int = typer.Option(1, help="Fold whose test plants give the states."),
            reps: int = typer.Option(12, min=1, help="Cycles; each gives n - 1 states."),
            out: Path | None = typer.Option(None, help="Also write ranking.json/.md here.")
            ) -> None:
    """How well each planner's scores rank the views against their true new points."""
    from sslnbv.evaluation.ranking import ranking_quality, write_ranking

    specs = [PlannerSpec(p) for p in items(planners)]
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)  # a folder it cannot write fails first
    result = ranking_quality(world.build(), specs, fold, reps, seed=seed)
    output(result, json_out, write_ranking(result, out))


@command
@with_specs(world=WorldSpec, job=TrainSpec, actors=ActorConfig, defaults={"actors": 0},
            hide=("workers",))
def train(world: WorldSpec, job: TrainSpec, actors: ActorConfig, json_out: bool = JSON,
          out: Path = typer.Option(..., help="Run directory: checkpoint.pt, metrics.csv.")
          ) -> None:
    """Train SSL-NBV online or PC-NBV offline on a fold's training plants."""
    from sslnbv.learning.train import train_method

    options = {k: getattr(job, k) for k in job.__dataclass_fields__ if k != "method"}
    r = train_method(job.method, world.build(), out, actors if actors.actors else None,
                     **options)
    output(r, json_out, f"{job.method}: {r['iterations']} iterations, {r['annotations']} "
           f"annotations, checkpoint {r['checkpoint']}")


@command
def average(checkpoints: list[Path] = typer.Argument(..., help="One run's snapshots, oldest "
                                                     "first."),
            out: Path = typer.Option(..., help="Checkpoint file to write."),
            json_out: bool = JSON) -> None:
    """Average a run's snapshots into one network (SWA); BatchNorm measured again."""
    from sslnbv.learning.averaging import average_checkpoints

    if out.is_dir():
        raise ValueError(f"--out {out} is a folder; give a checkpoint file")
    r = average_checkpoints(list(checkpoints), out)
    output(r, json_out, f"averaged the networks at iterations "
           f"{', '.join(str(s['iteration']) for s in r['averaged_from'])}; BatchNorm "
           f"measured on {r['batchnorm_samples']} samples -> {out}")


@command
@with_specs(execution=Execution)
def experiment(execution: Execution, name: str = typer.Argument(..., help="s1, s2 or rw."),
               seed: int = SEED,
               budget: str = typer.Option("fast", help="tiny, fast (hours on a CPU), paper."),
               out: Path = typer.Option(..., help="Experiment directory; ends in report.md."),
               init: Path | None = typer.Option(None, help="s2/rw: S1 SSL-NBV to fine-tune."),
               init_pcnbv: Path | None = typer.Option(None, help="s2/rw: the S1 PC-NBV."),
               force: bool = typer.Option(False, help="Redo every stage (default: resume)."),
               folds: str | None = typer.Option(None, help="Folds instead of the budget's, "
                                                "e.g. 1,2,3,4,5; a rerun adds them.")) -> None:
    """Run a whole experiment of the paper: training, every planner, report.md; a rerun
    into --out resumes from what it holds."""
    from sslnbv.files import check_folder
    from sslnbv.studies.experiment import run_experiment

    report = run_experiment(name, check_folder(out), budget, seed, execution, init,
                            force=force, folds=ints(folds) if folds else None,
                            init_pcnbv=init_pcnbv)
    console.print(f"report written to {report}")


@command
@with_specs(execution=Execution)
def sweep(execution: Execution, json_out: bool = JSON,
          spec: Path = typer.Argument(..., help="The grid: a TOML file (docs: scale.md)."),
          out: Path = typer.Option(..., help="Sweep directory; ends in sweep.md, .json.")
          ) -> None:
    """Train and evaluate a grid of (scenario, method, label, preset, seed): one table with
    paired tests against the spec's baseline; a rerun into --out resumes."""
    from sslnbv.files import check_folder
    from sslnbv.studies.sweep import read_spec, run_sweep

    table = run_sweep(read_spec(spec), check_folder(out), execution)
    rows = json.loads((table.parent / "sweep.json").read_text())
    output({"table": str(table), "rows": rows}, json_out, table.read_text(),
           f"table written to {table}")


@command
def demo(out: Path = typer.Option(Path("demo-out"), help="Where the report goes."),
         seed: int = SEED, workers: int = WORKERS) -> None:
    """The shipped SSL-NBV network against the classic planners on unseen tomatoes, online
    fine-tuning on peppers, pictures of a scan: report.md in a few minutes."""
    from sslnbv.files import check_folder
    from sslnbv.studies.demo import run_demo

    report = run_demo(check_folder(out), seed, workers or None)
    output(None, False, report.read_text(), f"report written to {report}")


@command
def bench(json_out: bool = JSON, quick: bool = typer.Option(False, help="A fast smoke run."),
          threads: int = typer.Option(0, min=0, help="Torch threads (0: torch's default)."),
          precision: str = typer.Option("auto", help="fp32, bf16 or auto.")) -> None:
    """The speed table: IG prediction per planner, capture, novelty, an iteration, a
    training step, against this machine's GEMM rate (Table 1)."""
    from sslnbv.bench.measure import run_bench
    from sslnbv.bench.table import render_bench

    result = run_bench(quick=quick, threads=threads or None, precision=precision)
    output(result, json_out, *render_bench(result))


@command
@with_specs(world=WorldSpec, topics=BagTopics, defaults={"scenario": "rw"})
def import_bag(world: WorldSpec, topics: BagTopics,
               bag: Path = typer.Argument(..., help="A ROS 1 .bag or a ROS 2 bag folder."),
               out: Path = typer.Option(..., help="Dataset directory to write.")) -> None:
    """Import a ROS bag (PointCloud2 or depth + CameraInfo, /tf, /tf_static) as a dataset;
    --scenario's filters are applied (default here: rw) and --views-file is in --frame."""
    from sslnbv.world.rosbag import bag_to_dataset

    scen = world.build()
    matched = bag_to_dataset(bag, out, scen, topics)
    missing = sorted(set(range(scen.n_candidates)) - set(matched))
    console.print(f"dataset written to {out}: {len(matched)} of {scen.n_candidates} views"
                  + (f"; no capture for views {missing}" if missing else ""))


@command
@with_specs(world=WorldSpec, planner=PlannerSpec, hide=("votes", "mirror", "move_cost_per_m"),
            defaults={"name": "random"})
def show(world: WorldSpec, planner: PlannerSpec, units: str | None = UNITS,
         json_out: bool = JSON, seed: int = SEED,
         plant: str = typer.Option(..., help="Built-in id (T3), toy, or a mesh file."),
         out: Path = typer.Option(..., help="Folder for the PNGs and show.json."),
         views: int | None = typer.Option(None, help="Views of the cycle (default: n)."),
         rerun: Path | None = typer.Option(None, help="Also log to this Rerun .rrd.")) -> None:
    """Run one reconstruction cycle and draw it: the plant, the candidate views and the
    planner's scores, the cloud after each view, R per view."""
    from sslnbv.evaluation.show import show_cycle

    r = show_cycle(world.build(), plant, planner.name, out, seed=seed, views=views,
                   checkpoint=Path(planner.checkpoint) if planner.checkpoint else None,
                   units=units, rerun=rerun)
    ratio = r["recon_ratio"]
    output(r, json_out, *(f"view {i + 1:2d}: candidate {v:3d}   IG {r['ig'][i]:.4f}"
                          + (f"   R {ratio[i]:.4f}" if ratio else "")
                          for i, v in enumerate(r["views"])),
           f"pictures written to {out}: {', '.join(r['pictures'].values())}, show.json"
           + (f"; recording {rerun}" if rerun else ""))
