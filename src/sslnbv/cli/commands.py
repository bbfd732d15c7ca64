"""The commands (README, "Commands"): world (plants, scan, collect), evaluation and learning."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import typer

from sslnbv.cli.app import command, emit_json
from sslnbv.planners import planner_names
from sslnbv.progress import console, progress_bar

SCENARIO_HELP = ("Scenario: s1, s2 or rw (paper section 2.2); s1-99 or s1-297 (S1 with "
                 "finer angles and heights, rings tilted up and down).")
VIEWS_FILE_HELP = "Custom candidate set: one pose 'x y z qx qy qz qw' per line, or JSON."
SENSOR_HELP = ("A robot instead of the simulator: module:factory or file.py:factory, "
               "factory(scenario) -> a driver with move_to(pose) and capture() "
               "(README, 'Use it on your robot').")
PLANNER_HELP = ("One of " + ", ".join(planner_names()) + " (sslnbv.planners: a planner "
                "registered by name, or another package's entry point).")
BACKEND_HELP = ("Where the cycles run: local (worker processes here) or ray (Ray tasks; "
                "pip install -e '.[ray]'). Same results either way.")
RAY_ADDRESS_HELP = ("--backend ray: the cluster to join, HOST:PORT or auto (the one "
                    "`ray start` runs here); default RAY_ADDRESS, else a new local instance.")
LABEL_HELP = ("IG label: share (Eq. 2, the paper's), count, log_count, growth "
              "(sslnbv.geometry.metrics).")


def _scenario(name: str, views_file: Path | None):
    from sslnbv.world.scenarios import get_scenario

    return get_scenario(name, views_file)


def _csv(text: str | None) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()] if text else []


def _organ_weights(text: str | None) -> dict[str, float] | None:
    """``fruit=5,flower=2`` -> ``{"fruit": 5.0, "flower": 2.0}`` (None: not given)."""
    weights = {}
    for item in _csv(text):
        organ, _, value = item.partition("=")
        try:
            weights[organ.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--organ-weights needs ORGAN=WEIGHT pairs, e.g. fruit=5,"
                             f"flower=2; got {item!r}") from None
    return weights or None


def _validate(units: str | None = None, out_dir: Path | None = None,
              **counts: tuple[int | None, int]) -> None:
    """Fail before any work on a bad ``--units``, an ``--out`` folder that is a file, or a
    count under its minimum, given as ``option=(value, minimum)`` (None: not given)."""
    from sslnbv.files import check_folder
    from sslnbv.world.meshfile import UNIT_SCALE_M

    if out_dir is not None:
        check_folder(out_dir)
    if units is not None and units not in UNIT_SCALE_M:
        raise ValueError(f"--units must be one of {', '.join(UNIT_SCALE_M)}, got {units!r}")
    for option, (value, low) in counts.items():
        if value is not None and value < low:
            raise ValueError(f"--{option} must be at least {low}, got {value}")


@command
def plants(
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
    calibrate: bool = typer.Option(False, help="Measure planner difficulty on S1 (slow)."),
    reps: int = typer.Option(20, help="Cycles per plant class for --calibrate."),
    seed: int = typer.Option(0, help="Seed of --calibrate."),
    workers: int = typer.Option(0, help="Worker processes for --calibrate (0: all cores)."),
) -> None:
    """List the built-in plant models (T1-T10 tomato, P1-P3 pepper)."""
    from sslnbv.world.plants import list_plants

    _validate(reps=(reps, 1), workers=(workers, 0), seed=(seed, 0))

    rows = list_plants()
    report = None
    if calibrate:
        from sslnbv.studies.calibration import calibrate_plants

        report = calibrate_plants(reps=reps, seed=seed, workers=workers or None)
    if json_out:
        emit_json({"plants": rows, **({"calibration": report} if report else {})})
        return
    from rich.table import Table

    table = Table(title="Built-in plants")
    for col in ("id", "species", "class", "height_m", "triangles"):
        table.add_column(col)
    for r in rows:
        table.add_row(r["id"], r["species"], r["class"], f"{r['height_m']:.3f}",
                      str(r["triangles"]))
    console.print(table)
    if report:
        from sslnbv.studies.calibration import calibration_table

        console.print(calibration_table(report))


@command
def scan(
    plant: str = typer.Option(..., help="Built-in id (T3) or a mesh file."),
    scenario: str = typer.Option("s1", help=SCENARIO_HELP),
    views: str = typer.Option(..., help="Candidate view indices, e.g. 0,11,22."),
    pose: str = typer.Option("0,0,0", help="Plant pose DX,DY,THETA_DEG."),
    out: Path | None = typer.Option(None, help="Write the fused cloud to this PLY file."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
    units: str | None = typer.Option(None, help="m or mm, where a mesh file does not say."),
    views_file: Path | None = typer.Option(None, help=VIEWS_FILE_HELP),
    seed: int = typer.Option(0, help="Seed of the sensor noise (RW)."),
    sensor: str | None = typer.Option(None, help=SENSOR_HELP),
) -> None:
    """Simulate the camera (or drive the --sensor) at candidate views and fuse the clouds."""
    from sslnbv.env.factory import CycleFactory
    from sslnbv.geometry.cloud import write_ply
    from sslnbv.world.scenarios import Placement

    _validate(units, seed=(seed, 0))
    scen = _scenario(scenario, views_file)
    try:
        dx, dy, theta = (float(x) for x in pose.split(","))
        indices = [int(v) for v in _csv(views)]
    except ValueError:
        raise ValueError("--pose needs DX,DY,THETA_DEG and --views integers, "
                         "e.g. --pose 0.02,-0.04,40 --views 0,11,22") from None
    _check_views(indices, scen.n_candidates)
    if out is not None and out.is_dir():
        raise IsADirectoryError(f"--out {out} is a folder; give a PLY file name, e.g. "
                                f"{out / 'fused.ply'}")
    base = np.asarray(scen.plant_base_m)
    placement = Placement((base[0] + dx, base[1] + dy, base[2]), theta)
    factory = CycleFactory(scen, (plant,), units=units, sensor=sensor)
    factory.check_plants(placement)
    cycle = factory.simulate(plant, placement, np.random.default_rng(seed))
    state = cycle.reset(indices[0])
    for v in indices[1:]:
        state = cycle.step(v)
    if out is not None:
        write_ply(out, state.accumulated)
    result = {"points": int(len(state.accumulated)), "ig": [round(g, 6) for g in state.ig],
              "recon_ratio": [round(r, 6) for r in state.recon_ratio]}
    if json_out:
        emit_json(result)
    else:
        for i, v in enumerate(indices):
            ratio = f"   R {state.recon_ratio[i]:.4f}" if state.recon_ratio else ""
            console.print(f"view {v:3d}: IG {state.ig[i]:.4f}{ratio}")
        console.print(f"fused cloud: {result['points']} points")


def _check_views(indices: list[int], n_candidates: int) -> None:
    if not indices:
        raise ValueError("--views needs at least one view index")
    bad = [v for v in indices if not 0 <= v < n_candidates]
    if bad:
        raise ValueError(f"--views {','.join(map(str, bad))} out of range: the scenario has "
                         f"views 0..{n_candidates - 1}")


@command
def collect(
    scenario: str = typer.Option("s1", help=SCENARIO_HELP),
    plants_: str = typer.Option(..., "--plants", help="Plants, e.g. T1,T2 or mesh files."),
    out: Path = typer.Option(..., help="Dataset directory to write."),
    poses: int = typer.Option(4, help="Random plant poses per plant (RW: its 4 rotations)."),
    seed: int = typer.Option(0, help="Seed of the poses and the sensor noise."),
    units: str | None = typer.Option(None, help="m or mm, where a mesh file does not say."),
    views_file: Path | None = typer.Option(None, help=VIEWS_FILE_HELP),
) -> None:
    """Write a pre-collected dataset: every candidate view of every plant pose."""
    from sslnbv.env.factory import CycleFactory
    from sslnbv.files import held_directory
    from sslnbv.world.dataset import collect_dataset, default_placements

    _validate(units, poses=(poses, 1), seed=(seed, 0))
    scen = _scenario(scenario, views_file)
    rng = np.random.default_rng(seed)
    factory = CycleFactory(scen, tuple(_csv(plants_)), units=units)
    with held_directory(out):
        factory.check_plants()
        sources = {}
        for plant in factory.plants:
            name = Path(plant).stem if Path(plant).suffix else plant
            for placement in default_placements(scen, poses, rng):
                sources[(name, placement.label())] = factory.source(plant, placement, rng)
        with progress_bar("collecting views", len(sources) * scen.n_candidates) as progress:
            collect_dataset(out, scen, sources, progress=progress)
    console.print(f"dataset written to {out} ({len(sources)} plant poses)")


@command
def evaluate(
    scenario: str = typer.Option("s1", help=SCENARIO_HELP),
    planner: str = typer.Option(..., help=PLANNER_HELP),
    checkpoint: Path | None = typer.Option(None, help="Checkpoint of pcnbv / sslnbv."),
    folds: str | None = typer.Option(None, help="Folds to run, e.g. 1,3 (default: all)."),
    reps: int = typer.Option(50, help="Repetitions per fold."),
    plants_: str | None = typer.Option(None, "--plants", help="Test plants instead of folds "
                                       "(ids or mesh files): one fold of these."),
    dataset: Path | None = typer.Option(None, help="Replay a pre-collected dataset."),
    out: Path = typer.Option(..., help="Result directory."),
    seed: int = typer.Option(0, help="Seed of poses and start views (paired across planners)."),
    workers: int = typer.Option(0, help="Worker processes (0: all cores)."),
    compare: str | None = typer.Option(None, help="Other result dirs to plot with this one."),
    units: str | None = typer.Option(None, help="m or mm, where a mesh file does not say."),
    views_file: Path | None = typer.Option(None, help=VIEWS_FILE_HELP),
    json_out: bool = typer.Option(False, "--json", help="Print summary.json on stdout."),
    label: str | None = typer.Option(None, help=LABEL_HELP + " The label ig-oracle "
                                     "maximises; default: the checkpoint's, else share."),
    allow_seen_plants: bool = typer.Option(False, help="Evaluate a checkpoint on plants it "
                                           "was trained on (refused otherwise)."),
    sensor: str | None = typer.Option(None, help=SENSOR_HELP),
    move_cost: float = typer.Option(0.0, help="lambda per m: a planner that scores views "
                                    "takes gain / best gain - lambda x camera path length "
                                    "(0: the paper's choice)."),
    stop_gain_ratio: float | None = typer.Option(None, help="End a cycle early when the "
                                                 "planner's best gain falls under this "
                                                 "share of the cycle's peak (e.g. 0.8)."),
    distance_budget: float | None = typer.Option(None, help="End a cycle rather than move "
                                                 "the camera past this path length (m)."),
    organ_weights: str | None = typer.Option(None, help="Weight captured points by organ "
                                             "in the IG label, e.g. fruit=5 (others 1; "
                                             "what ig-oracle maximises)."),
    votes: int = typer.Option(1, help="pcnbv / sslnbv: average the prediction over this "
                              "many turns of the world (full-cylinder view sets: S1, S2)."),
    mirror: bool = typer.Option(False, help="pcnbv / sslnbv: each vote also predicts on "
                                "the world's mirror image (S1, S2)."),
    backend: str = typer.Option("local", help=BACKEND_HELP),
    ray_address: str | None = typer.Option(None, help=RAY_ADDRESS_HELP),
) -> None:
    """Reconstruction cycles with one planner over the K-fold test sets; a rerun into
    --out runs only the cycles not finished yet."""
    from sslnbv.evaluation.crossval import EvalConfig, run_evaluation
    from sslnbv.ray_support import check_backend

    _validate(units, out, reps=(reps, 1), workers=(workers, 0), seed=(seed, 0),
              votes=(votes, 1))
    check_backend(backend)
    config = EvalConfig(
        checkpoint=checkpoint, folds=[int(f) for f in _csv(folds)] or None, reps=reps,
        plants=tuple(_csv(plants_)) or None, dataset=dataset, seed=seed,
        workers=workers or None, units=units, label=label,
        allow_seen_plants=allow_seen_plants, sensor=sensor, move_cost_per_m=move_cost,
        stop_gain_ratio=stop_gain_ratio, distance_budget_m=distance_budget,
        organ_weights=_organ_weights(organ_weights), votes=votes, mirror=mirror,
        backend=backend, ray_address=ray_address)
    summary = run_evaluation(_scenario(scenario, views_file), planner, out, config,
                             [Path(d) for d in _csv(compare)])
    if json_out:
        emit_json(summary)
    else:
        from sslnbv.evaluation.stats import views_to_text

        console.print(f"{planner}: views to 0.8 = {views_to_text(summary, 0.8)}, to 0.9 = "
                      f"{views_to_text(summary, 0.9)}, final R = "
                      f"{summary['final_recon_ratio']:.3f}  ->  {out}")


@command
def models(
    json_out: bool = typer.Option(False, "--json", help="Print the model cards as JSON."),
) -> None:
    """The trained networks shipped with the package; pass a name as --checkpoint."""
    from sslnbv.learning.pretrained import model_card, pretrained_names

    cards = [model_card(n) for n in pretrained_names()]
    if json_out:
        emit_json({"models": cards})
        return
    from rich.table import Table

    table = Table(title="Shipped networks (--checkpoint NAME)",
                  caption="trained on the scenario's other plants; label coverage: PC-NBV "
                  "(--json: every field)")
    for col in ("name", "label", "updates", "test plants", "AUC"):
        table.add_column(col, no_wrap=True)
    for c in cards:
        swa = c.get("averaged_from")
        table.add_row(c["name"], c["label"], str(c["iterations"]) + (
                      f" SWA {min(swa)}-{max(swa)}" if swa else ""),
                      ",".join(c["test_plants"]), f"{c['test_result']['auc']:.3f}")
    console.print(table)


NAMES_HELP = ("A name per directory: --names ours,random, or once per directory "
              "(--names 'ours, SWA' --names random) for names with commas.")


def _dir_names(names: list[str] | None, n_dirs: int) -> list[str] | None:
    """--names: one text split on commas, or one option per directory taken as given."""
    if not names:
        return None
    return _csv(names[0]) if len(names) == 1 and n_dirs > 1 else names


def _paired_rows(dirs: list[Path], names: list[str] | None, folds: str | None,
                 against: int = 0, column: str = "recon_ratio") -> list[dict]:
    """``comparison_rows`` of evaluate results from the --names and --folds texts."""
    from sslnbv.evaluation.compare import comparison_rows

    labels = _dir_names(names, len(dirs))
    if labels is not None and len(labels) != len(dirs):
        raise ValueError(f"--names gives {len(labels)} names for {len(dirs)} directories")
    return comparison_rows(dirs, labels, against, [int(f) for f in _csv(folds)] or None,
                           column)


def _scenario_of(run_dir: Path) -> str:
    """The scenario an evaluation's ``summary.json`` names ("" where it has none)."""
    from sslnbv.evaluation.compare import first_fold_dir

    summary = first_fold_dir(run_dir) / "summary.json"
    return json.loads(summary.read_text()).get("scenario", "") if summary.is_file() else ""


@command
def plot(
    dirs: list[Path] = typer.Argument(..., help="Result directories of `sslnbv evaluate` "
                                      "(a {fold} pattern as in `sslnbv compare`)."),
    out: Path = typer.Option(Path("recon_ratio.png"), help="PNG to write."),
    names: list[str] | None = typer.Option(None, help=NAMES_HELP),
    folds: str | None = typer.Option(None, help="Only these folds' cycles (paired dirs)."),
    title: str | None = typer.Option(None, help="Figure title."),
    distance: bool = typer.Option(False, help="Beside R against views, R against the "
                                  "distance the camera travelled."),
    column: str = typer.Option("recon_ratio", help="The runs.csv curve to plot, e.g. "
                               "recon_ratio_fruit (cycles whose plant has fruit)."),
) -> None:
    """Plot several planners' reconstruction curves with CI bands in one figure (Fig. 7)."""
    from sslnbv.evaluation.figures import plot_recon_and_distance, plot_recon_curves

    if distance and column != "recon_ratio":
        raise ValueError("--distance plots R itself; leave out --column or --distance")
    rows = _paired_rows(dirs, names, folds, column=column)
    if title is None and column != "recon_ratio":
        title = f"{column}, mean and 95 % CI over the cycles that have it"
    scenario = _scenario_of(dirs[0])
    summaries = [{**r["summary"], **(r["travel"] or {}), "label": r["name"],
                  "scenario": scenario} for r in rows]
    if distance and any(r["travel"] is None for r in rows):
        raise ValueError("--distance needs runs.csv files with a distance_m column: "
                         "evaluate again with this sslnbv")
    (plot_recon_and_distance if distance else plot_recon_curves)(summaries, out, title)
    console.print(f"figure written to {out}")


@command
def compare(
    dirs: list[Path] = typer.Argument(..., help="Result directories of `sslnbv evaluate` "
                                      "(same scenario, folds, reps and seed); one with "
                                      "{fold} in it, e.g. 'runs/f{fold}-sslnbv', stands "
                                      "for one evaluation per fold."),
    names: list[str] | None = typer.Option(None, help=NAMES_HELP),
    against: int = typer.Option(0, help="Index of the directory the others are tested "
                                "against (0: the first)."),
    out: Path | None = typer.Option(None, help="Also write the table to this markdown file."),
    folds: str | None = typer.Option(None, help="Only these folds' cycles, e.g. 1 or 1,3."),
    column: str = typer.Option("recon_ratio", help="The runs.csv curve to compare, e.g. "
                               "recon_ratio_fruit (cycles whose plant has fruit)."),
) -> None:
    """One table of several planners with paired differences and p-values (t-test)."""
    from sslnbv.evaluation.compare import comparison_markdown

    if not 0 <= against < len(dirs):
        raise ValueError(f"--against must index one of the {len(dirs)} directories")
    rows = _paired_rows(dirs, names, folds, against, column)
    table = comparison_markdown(rows, rows[against]["name"],
                                "R" if column == "recon_ratio" else column)
    if out is not None:
        out.write_text(table)
    console.print(table)


@command
def ranking(
    planners: str = typer.Option(..., help="Planners that score views, comma-separated: a "
                                 "name, or NAME@CHECKPOINT (e.g. voxel,sslnbv@s1-fold1)."),
    scenario: str = typer.Option("s1", help=SCENARIO_HELP),
    fold: int = typer.Option(1, help="Fold whose test plants the states come from."),
    reps: int = typer.Option(12, help="Cycles; each gives n - 1 states."),
    seed: int = typer.Option(0, help="Seed of the cycles and of the random views."),
    out: Path | None = typer.Option(None, help="Also write ranking.json and ranking.md here."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """How well each planner's scores rank the views against their true new points."""
    from sslnbv.evaluation.ranking import PlannerSpec, ranking_markdown, ranking_quality

    _validate(None, out, reps=(reps, 1), seed=(seed, 0))
    specs = [PlannerSpec.parse(p) for p in _csv(planners)]
    result = ranking_quality(_scenario(scenario, None), specs, fold, reps, seed=seed)
    table = "\n".join(ranking_markdown(result)) + "\n"
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "ranking.json").write_text(json.dumps(result, indent=1))
        (out / "ranking.md").write_text(table)
    if json_out:
        emit_json(result)
    else:
        console.print(table)


@command
def train(
    method: str = typer.Option("sslnbv", help="sslnbv (online, weakly supervised) or pcnbv "
                                             "(offline, strongly supervised)."),
    scenario: str = typer.Option("s1", help=SCENARIO_HELP),
    fold: int = typer.Option(1, help="Cross-validation fold: its test plants are never seen."),
    iterations: int | None = typer.Option(None, help="T, training iterations (sslnbv) or "
                                          "optimisation steps (pcnbv); default: the paper's."),
    preset: str = typer.Option("paper", help="paper, fast (CPU) or tiny (tests)."),
    init: Path | None = typer.Option(None, help="Start from this checkpoint (fine-tuning)."),
    resume: bool = typer.Option(False, help="Continue the run in --out where it stopped."),
    overwrite: bool = typer.Option(False, help="Replace the run already in --out."),
    out: Path = typer.Option(..., help="Run directory: checkpoint.pt and metrics.csv."),
    seed: int = typer.Option(0, help="Seed of the run."),
    plants_: str | None = typer.Option(None, "--plants", help="Training plants instead of "
                                       "the fold's (ids or mesh files)."),
    dataset: Path | None = typer.Option(None, help="Train on a pre-collected dataset."),
    samples: int | None = typer.Option(None, help="pcnbv: F, offline training samples."),
    units: str | None = typer.Option(None, help="m or mm, where a mesh file does not say."),
    views_file: Path | None = typer.Option(None, help=VIEWS_FILE_HELP),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON summary at the end."),
    label: str | None = typer.Option(None, help=LABEL_HELP + " pcnbv also: coverage "
                                     "(ground truth, its default). Default: --init's, else "
                                     "the method's."),
    precision: str | None = typer.Option(None, help="fp32, bf16 or auto (bf16 where the "
                                         "hardware has it). Default: the preset's."),
    sensor: str | None = typer.Option(None, help=SENSOR_HELP),
    settings: list[str] | None = typer.Option(None, "--set", help="KEY=VALUE: any field of "
                                              "the method's config (SSLConfig / "
                                              "OfflineConfig in sslnbv.learning.config), "
                                              "e.g. --set rho=0.9 --set network.knn=8; "
                                              "applied last, recorded in the checkpoint."),
    actors: int = typer.Option(0, help="sslnbv: k robots, each with its own simulated "
                               "plant, feeding one learner (0: the sequential loop; 1 is "
                               "the same run through the actor machinery)."),
    sync_every: int = typer.Option(1, help="--actors: rounds between refreshes of the "
                                   "actors' weights (a round: one motion of each)."),
    backend: str = typer.Option("local", help="--actors: local (the actors take turns "
                                "here) or ray (one Ray actor each, in parallel)."),
    ray_address: str | None = typer.Option(None, help=RAY_ADDRESS_HELP),
) -> None:
    """Train SSL-NBV online or PC-NBV offline on a fold's training plants."""
    from sslnbv.learning.actors import ActorConfig
    from sslnbv.learning.train import train_method

    _validate(units, iterations=(iterations, 1), samples=(samples, 1), seed=(seed, 0),
              actors=(actors, 0), sync_every=(sync_every, 1))
    actor_config = ActorConfig(actors, sync_every, backend, ray_address) if actors else None
    if resume and overwrite:
        raise ValueError("--resume continues the run in --out, --overwrite replaces it: "
                         "choose one")
    result = train_method(
        method=method, scenario=_scenario(scenario, views_file), fold=fold,
        iterations=iterations, preset=preset, init=init, resume=resume, out_dir=out,
        seed=seed, plants=tuple(_csv(plants_)) or None, dataset=dataset, samples=samples,
        units=units, label=label, precision=precision, overwrite=overwrite, sensor=sensor,
        settings=settings or (), actors=actor_config)
    if json_out:
        emit_json(result)
    else:
        console.print(f"{method}: {result['iterations']} iterations, "
                      f"{result['annotations']} annotations, checkpoint {result['checkpoint']}")


@command
def average(
    checkpoints: list[Path] = typer.Argument(..., help="Snapshots of one run, oldest first "
                                             "(e.g. RUN/checkpoint-5000.pt ... "
                                             "RUN/checkpoint-10000.pt)."),
    out: Path = typer.Option(..., help="Checkpoint file to write."),
    json_out: bool = typer.Option(False, "--json", help="Print what was done as JSON."),
) -> None:
    """Average a run's snapshots into one network (SWA); BatchNorm measured again."""
    from sslnbv.learning.averaging import average_checkpoints

    if out.is_dir():
        raise ValueError(f"--out {out} is a folder; give a checkpoint file, e.g. "
                         f"{out / 'checkpoint-swa.pt'}")
    result = average_checkpoints(list(checkpoints), out)
    if json_out:
        emit_json(result)
    else:
        iterations = ", ".join(str(s["iteration"]) for s in result["averaged_from"])
        console.print(f"averaged the networks at iterations {iterations}; BatchNorm "
                      f"measured on {result['batchnorm_samples']} replayed samples -> {out}")


@command
def experiment(
    name: str = typer.Argument(..., help="s1, s2 or rw."),
    budget: str = typer.Option("fast", help="tiny (minutes), fast (hours on a CPU) or paper."),
    out: Path = typer.Option(..., help="Experiment directory; ends in report.md."),
    seed: int = typer.Option(0, help="Seed of training and of the evaluation episodes."),
    workers: int = typer.Option(0, help="Worker processes: the evaluations' "
                                "cycles, and the training runs (a method on a fold) side by side "
                                "(0: all cores)."),
    init: Path | None = typer.Option(None, help="s2/rw: the S1 SSL-NBV checkpoint to "
                                    "fine-tune (default: train it first at this budget)."),
    init_pcnbv: Path | None = typer.Option(None, help="s2/rw: the S1 PC-NBV checkpoint "
                                           "(default: train it first at this budget)."),
    force: bool = typer.Option(False, help="Redo every stage; by default a rerun into the "
                               "same --out resumes training runs and evaluations (the "
                               "cycles kept in each records.jsonl)."),
    backend: str = typer.Option("local", help=BACKEND_HELP),
    ray_address: str | None = typer.Option(None, help=RAY_ADDRESS_HELP),
    folds: str | None = typer.Option(None, help="Folds to run instead of the budget's "
                                     "(fast: 1), e.g. 1,2,3,4,5; a rerun adds them."),
) -> None:
    """Run a whole experiment of the paper: training, every planner, report.md; a rerun
    into --out resumes from what it holds."""
    from sslnbv.studies.experiment import run_experiment

    _validate(out_dir=out, workers=(workers, 0), seed=(seed, 0))
    report = run_experiment(name, out, budget, seed, workers or None, init,
                            backend=backend, ray_address=ray_address, force=force,
                            folds=tuple(int(f) for f in _csv(folds)) if folds else None,
                            init_pcnbv=init_pcnbv)
    console.print(f"report written to {report}")


@command
def sweep(
    spec: Path = typer.Argument(..., help="The grid: a TOML file of scenario, method, label, "
                                "preset and seed lists and the protocol (README, 'Running "
                                "at scale')."),
    out: Path = typer.Option(..., help="Sweep directory; ends in sweep.md and sweep.json."),
    backend: str = typer.Option("local", help=BACKEND_HELP),
    ray_address: str | None = typer.Option(None, help=RAY_ADDRESS_HELP),
    workers: int = typer.Option(0, help="--backend local: worker processes (0: all cores)."),
    json_out: bool = typer.Option(False, "--json", help="Print the table's rows as JSON."),
) -> None:
    """Train and evaluate a grid of (scenario, method, label, preset, seed): one table with
    paired tests against the spec's baseline; a rerun into --out resumes. The seeds are
    the spec's `seed` list."""
    import json

    from sslnbv.ray_support import check_backend
    from sslnbv.studies.sweep import read_spec, run_sweep

    _validate(out_dir=out, workers=(workers, 0))
    check_backend(backend)
    table = run_sweep(read_spec(spec), out, backend, ray_address, workers or None)
    if json_out:
        emit_json({"table": str(table),
                   "rows": json.loads((table.parent / "sweep.json").read_text())})
        return
    console.print(table.read_text())
    console.print(f"table written to {table}")


@command
def demo(
    out: Path = typer.Option(Path("demo-out"), help="Where the report goes."),
    seed: int = typer.Option(0, help="Seed of the cycles and the fine-tuning."),
    workers: int = typer.Option(0, help="Worker processes (0: all cores)."),
) -> None:
    """The shipped SSL-NBV network against the classic planners on unseen tomatoes, online
    fine-tuning on peppers, pictures of a scan: report.md in a few minutes."""
    from sslnbv.studies.demo import run_demo

    _validate(out_dir=out, seed=(seed, 0), workers=(workers, 0))

    report = run_demo(out, seed, workers or None)
    console.print(report.read_text())
    console.print(f"report written to {report}")


@command
def bench(
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
    quick: bool = typer.Option(False, help="A fast smoke run (smaller camera, fewer trials)."),
    threads: int = typer.Option(0, help="Torch threads (0: torch's default; --quick: 1)."),
    precision: str = typer.Option("auto", help="Network figures in fp32, bf16 or auto "
                                  "(bf16 where the hardware has it)."),
) -> None:
    """The speed table: IG prediction per planner, capture, novelty, an iteration, a
    training step, against this machine's GEMM rate (Table 1)."""
    from sslnbv.bench.measure import run_bench
    from sslnbv.bench.table import render_bench

    _validate(threads=(threads, 0))

    result = run_bench(quick=quick, threads=threads or None, precision=precision)
    if json_out:
        emit_json(result)
        return
    for part in render_bench(result):
        console.print(part)


@command
def import_bag(
    bag: Path = typer.Argument(..., help="A ROS 1 .bag file or a ROS 2 bag directory."),
    frame: str = typer.Option(..., help="TF frame of the candidate views (robot base)."),
    views_file: Path = typer.Option(..., help=VIEWS_FILE_HELP + " In --frame."),
    out: Path = typer.Option(..., help="Dataset directory to write (replay: --dataset)."),
    cloud_topic: str | None = typer.Option(None, help="sensor_msgs/PointCloud2 topic."),
    depth_topic: str | None = typer.Option(None, help="sensor_msgs/Image depth topic "
                                           "(32FC1 m or 16UC1 mm), instead of clouds."),
    camera_info_topic: str | None = typer.Option(None, help="CameraInfo of --depth-topic."),
    scenario: str = typer.Option("rw", help=SCENARIO_HELP + " Its filters are applied."),
    plant: str = typer.Option("plant", help="Name of the plant in the dataset."),
    pose: str = typer.Option("pose0", help="Name of the plant pose in the dataset."),
    max_offset: float = typer.Option(0.05, help="Metres: captures farther from every "
                                     "candidate view are not used."),
) -> None:
    """Import a ROS bag (PointCloud2 or depth + CameraInfo, /tf, /tf_static) as a dataset."""
    from sslnbv.world.rosbag import BagTopics, bag_to_dataset

    topics = BagTopics(frame, cloud_topic, depth_topic, camera_info_topic, max_offset)
    scen = _scenario(scenario, views_file)
    matched = bag_to_dataset(bag, out, scen, topics, plant, pose)
    missing = sorted(set(range(scen.n_candidates)) - set(matched))
    console.print(f"dataset written to {out}: {len(matched)} of {scen.n_candidates} views"
                  + (f"; no capture for views {missing}" if missing else ""))


@command
def show(
    plant: str = typer.Option(..., help="Built-in id (T3), toy, or a mesh file."),
    scenario: str = typer.Option("s1", help=SCENARIO_HELP),
    planner: str = typer.Option("random", help="Any registered planner (see `evaluate`)."),
    checkpoint: Path | None = typer.Option(None, help="Checkpoint of pcnbv / sslnbv."),
    out: Path = typer.Option(..., help="Folder for the PNGs and show.json."),
    seed: int = typer.Option(0, help="Seed of the plant pose, the start view and the planner."),
    views: int | None = typer.Option(None, help="Views of the cycle (default: the "
                                     "scenario's n)."),
    rerun: Path | None = typer.Option(None, help="Also log the cycle to this Rerun recording "
                                      "(.rrd; pip install 'sslnbv[viz]')."),
    units: str | None = typer.Option(None, help="m or mm, where a mesh file does not say."),
    views_file: Path | None = typer.Option(None, help=VIEWS_FILE_HELP),
    json_out: bool = typer.Option(False, "--json", help="Print show.json on stdout."),
) -> None:
    """Run one reconstruction cycle and draw it: the plant, the candidate views and the
    planner's scores, the cloud after each view, R per view."""
    from sslnbv.evaluation.show import show_cycle

    result = show_cycle(_scenario(scenario, views_file), plant, planner, out,
                        checkpoint=checkpoint, seed=seed, views=views, units=units,
                        rerun=rerun)
    if json_out:
        emit_json(result)
        return
    for i, view in enumerate(result["views"]):
        ratio = f"   R {result['recon_ratio'][i]:.4f}" if result["recon_ratio"] else ""
        console.print(f"view {i + 1:2d}: candidate {view:3d}   IG {result['ig'][i]:.4f}{ratio}")
    console.print(f"pictures written to {out}: {', '.join(result['pictures'].values())}, "
                  f"show.json" + (f"; recording {rerun}" if rerun else ""))
