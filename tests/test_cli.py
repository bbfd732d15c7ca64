"""A CPU smoke run of every CLI command on tiny plants, checking what a user reads."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import sslnbv.cli.commands  # noqa: F401 - registers the commands
import sslnbv.cli.ros  # noqa: F401 - and the ROS ones
from sslnbv.cli import app
from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.learning.checkpoint import load_checkpoint
from sslnbv.world.scenarios import get_scenario

runner = CliRunner()


def invoke(*args: str) -> tuple[int, str]:
    result = runner.invoke(app, [str(a) for a in args])
    return result.exit_code, result.output


def json_of(output: str) -> dict:
    return json.loads(next(line for line in output.splitlines() if line.startswith("{")))


def test_plants_lists_sixteen():
    code, out = invoke("plants", "--json")
    assert code == 0
    ids = [p["id"] for p in json_of(out)["plants"]]
    assert ids == [f"T{i}" for i in range(1, 11)] + ["RT1", "RT2", "RT3", "P1", "P2", "P3"]


def test_scan_gives_ig_and_rising_ratio(tmp_path):
    code, out = invoke("scan", "--plant", "toy", "--views", "0,11,22", "--pose", "0.02,0,40",
                       "--json", "--out", tmp_path / "fused.ply")
    assert code == 0, out
    result = json_of(out)
    assert len(result["ig"]) == 3 and all(0 < g <= 1 for g in result["ig"])
    assert np.all(np.diff(result["recon_ratio"]) > 0)
    assert (tmp_path / "fused.ply").stat().st_size > 100


@pytest.mark.parametrize("args, message", [
    (("scan", "--plant", "T99", "--views", "0"), "unknown plant"),
    (("scan", "--plant", "toy", "--views", "0", "--pose", "1,2"), "--pose"),
    (("scan", "--plant", "{tmp}/missing/plant.obj", "--views", "0"), "plant.obj"),
    (("scan", "--plant", "toy", "--views", "0", "--out", "{tmp}"), "is a folder; give a PLY"),
    (("evaluate", "--planner", "nope", "--out", "{tmp}/x"), "unknown planner"),
    (("evaluate", "--planner", "sslnbv", "--plants", "toy", "--reps", "1", "--out", "{tmp}/x",
      "--checkpoint", "{tmp}/missing.pt"), "checkpoint"),
    (("evaluate", "--planner", "random", "--backend", "spark", "--out", "{tmp}/x"),
     "--backend must be one of local, ray"),
    (("train", "--method", "pcnbv", "--actors", "2", "--out", "{tmp}/t"),
         "--actors is a mode of online training"),
    (("sweep", "{tmp}/missing.toml", "--out", "{tmp}/s"), "missing.toml"),
    (("average", "s1-fold1", "--out", "{tmp}/a.pt"), "at least two checkpoints"),
    (("average", "s1-fold1", "s1-fold2", "--out", "{tmp}"), "is a folder"),
    (("sweep", "{tmp}/grid.toml", "--out", "{tmp}/s"), "SweepSpec has no field(s) ['budget']"),
    # the options of the commands' own specs, checked before any work, in their flags' terms
    # (a bool field's --no-X is still a flag)
    (("plants", "--calibrate", "--reps", "0"), "--reps must be at least 1, got 0"),
    (("collect", "--plants", "toy", "--poses", "0", "--out", "{tmp}/d"), "--poses must be at"),
    (("compare", "{tmp}", "{tmp}", "--against", "2"), "--against must index one of the 2 "),
    (("plot", "{tmp}", "{tmp}", "--names", "a,b,c"), "--names gives 3 names for 2 directories"),
    (("ranking", "--planners", "voxel,nope"), "--planners unknown planner 'nope'"),
    (("ranking", "--planners", "voxel", "--fold", "0"), "--fold must be at least 1, got 0"),
    (("experiment", "s1", "--no-force", "--folds", "one", "--out", "{tmp}/e"),
     "--folds expected integers"),
    (("demo", "--workers", "-1", "--out", "{tmp}/d"), "--workers must be at least 0, got -1"),
    (("bench", "--threads", "-2"), "--threads must be at least 0, got -2"),
    (("show", "--plant", "toy", "--seed", "-1", "--out", "{tmp}/s"), "--seed must be at least 0"),
    (("ros-sim", "--no-tour", "--width", "-1"), "--width must be at least 0, got -1"),
    (("ros-node", "--train", "--iterations", "0", "--out", "{tmp}/r"), "--iterations must be at"),
])
def test_bad_input_gives_one_clear_error(args, message, tmp_path):
    (tmp_path / "grid.toml").write_text('method = ["random"]\nbudget = "tiny"\n')
    code, out = invoke(*(a.format(tmp=tmp_path) for a in args))
    assert code == 2
    assert message in out and "Traceback" not in out


def test_collect_then_evaluate_on_the_dataset(tmp_path):
    data = tmp_path / "data"
    code, out = invoke("collect", "--plants", "toy", "--poses", "1", "--out", data)
    assert code == 0, out
    assert (data / "views.json").is_file() and len(list(data.glob("toy/*/view_*.ply"))) == 33
    res = tmp_path / "res"
    code, out = invoke("evaluate", "--planner", "random", "--plants", "toy", "--reps", "2",
                       "--views", "4", "--dataset", data, "--out", res, "--json")
    assert code == 0, out
    summary = json_of(out)
    assert summary["repetitions"] == 2 and len(summary["recon_ratio_mean"]) == 4
    for name in ("summary.json", "runs.csv", "recon_ratio.png"):
        assert (res / name).is_file()
    code, _ = invoke("plot", res, res, "--out", tmp_path / "both.png")
    assert code == 0 and (tmp_path / "both.png").is_file()


def test_evaluate_views_sets_the_cycle_length_and_the_job(tmp_path):
    args = ("evaluate", "--planner", "random", "--plants", "toy", "--reps", "1", "--workers",
            "1", "--out", tmp_path)
    code, out = invoke(*args, "--views", "4", "--json")
    assert code == 0, out
    summary = json_of(out)
    assert summary["views"] == 4 and len(summary["recon_ratio_mean"]) == 4
    code, out = invoke(*args, "--views", "5")  # another job: not mixed with the first
    assert code == 2 and "another evaluate job" in out, out
    code, out = invoke(*args, "--views", "34")
    assert code == 2 and "--views must be between 1 and 33 (the scenario's" in out, out


def test_train_tiny_then_evaluate_the_checkpoint(tmp_path, toy_objs, tiny_run):
    """The session's tiny run (``train``, conftest; its --json: test_robot) evaluated on a
    plant it never saw."""
    assert (tiny_run / "checkpoint.pt").is_file() and (tiny_run / "metrics.csv").is_file()
    code, out = invoke("evaluate", "--planner", "sslnbv", "--checkpoint",
                       tiny_run / "checkpoint.pt", "--plants", toy_objs[0], "--reps", "2",
                       "--views", "4", "--out", tmp_path / "e", "--json")
    assert code == 0, out
    assert json_of(out)["planner"] == "sslnbv"


def test_average_a_runs_snapshots(tmp_path, toy_objs):
    run = tmp_path / "run"
    code, out = invoke("train", "--preset", "tiny", "--iterations", "8", "--plants",
                       toy_objs[1], "--set", "snapshot_at=4,8", "--out", run)
    assert code == 0, out
    code, out = invoke("average", run / "checkpoint-4.pt", run / "checkpoint-8.pt", "--out",
                       run / "swa.pt", "--json")
    assert code == 0, out
    result = json_of(out)
    assert [s["iteration"] for s in result["averaged_from"]] == [4, 8]
    assert result["batchnorm_samples"] == 8 and (run / "swa.pt").is_file()


def test_train_with_two_actors_in_turn(tmp_path, toy_objs):
    code, out = invoke("train", "--preset", "tiny", "--iterations", "6", "--plants",
                       ",".join(toy_objs), "--actors", "2", "--out", tmp_path, "--json")
    assert code == 0, out
    assert json_of(out)["annotations"] == 6
    assert "staleness" in (tmp_path / "metrics.csv").read_text().splitlines()[0]


@pytest.mark.slow
def test_experiment_tiny_writes_a_report(tmp_path, toy_objs):
    from sslnbv.learning.train import offline_annotations
    from sslnbv.studies.experiment import Experiment, run_experiment

    world = replace(get_scenario("s1"), camera=CameraIntrinsics(160, 120),
                    plants=tuple(toy_objs), folds=((toy_objs[0],),))
    report = run_experiment(Experiment("s1", "tiny"), tmp_path, world)
    text = report.read_text()
    # one table against each SSL-NBV: the paper's label, and the count of new points
    for ref, other in (("sslnbv", "sslnbv:count"), ("sslnbv:count", "sslnbv")):
        table = text.split(f"### Against {ref}\n")[1].split("###")[0]
        rows = {line.split(" | ")[0][2:]: line for line in table.splitlines() if "|" in line}
        for planner in ("random", "predefined", "oracle", "pcnbv", other):
            assert rows[planner].count("p = ") == 3  # AUC, R(final) and distance travelled
        assert "(reference)" in rows[ref] and "two-sided paired t-test" in table
    assert load_checkpoint(tmp_path / "fold1" / "sslnbv-count" / "checkpoint.pt")[
        "train_config"]["label"] == "count"
    timing = [line for line in text.splitlines() if line.startswith(("| CPU (", "| GPU ("))]
    assert [line.split(" | ")[1] for line in timing] == ["sslnbv", "sslnbv:count", "pcnbv"]
    assert all(" ± " in line for line in timing)
    for name in ("recon_ratio.png", "annotation_efficiency.png"):
        assert (tmp_path / name).is_file()
    # Fig. 8: the network kept at A_ssl = 2 % of A_off = F x M (tiny: F = 24, M = 33)
    a_ssl = round(0.02 * 24 * 33)
    # known before PC-NBV trains, so SSL-NBV trains beside it, not after it
    assert offline_annotations(world, "tiny", 24) == load_checkpoint(
        tmp_path / "fold1" / "pcnbv" / "checkpoint.pt")["annotations"] == 24 * 33
    assert (tmp_path / "fold1" / "sslnbv" / f"checkpoint-{a_ssl}.pt").is_file()
    assert f"| 0.020 | {a_ssl} |" in text and "training stops" in text

    # a rerun resumes: nothing finished is trained again, no kept cycle is run again ...
    ckpts = [tmp_path / "fold1" / m / "checkpoint.pt" for m in ("sslnbv", "pcnbv")]
    stamps = [p.stat().st_mtime_ns for p in ckpts]
    kept = [tmp_path / "eval" / p / name for p in ("random", "sslnbv", "pcnbv")
            for name in ("records.jsonl", "runs.csv")]
    contents = [p.read_text() for p in kept]  # a cycle run again would have new timings
    shutil.rmtree(tmp_path / "eval" / "oracle")  # ... but a missing evaluation is redone
    assert run_experiment(Experiment("s1", "tiny"), tmp_path, world).read_text() == text
    assert [p.stat().st_mtime_ns for p in ckpts] == stamps
    assert [p.read_text() for p in kept] == contents
    assert (tmp_path / "eval" / "oracle" / "summary.json").is_file()
    run_experiment(Experiment("s1", "tiny", force=True), tmp_path, world)  # --force redoes all
    assert all(p.stat().st_mtime_ns > t for p, t in zip(ckpts, stamps, strict=True))
    journals = [(p, c) for p, c in zip(kept, contents, strict=True) if p.suffix == ".jsonl"]
    assert all(p.read_text() != c for p, c in journals)  # every cycle run afresh


@pytest.mark.slow
def test_experiment_rw_tiny_collects_fine_tunes_and_replays(tmp_path, toy_objs):
    from sslnbv.learning.config import TrainSpec
    from sslnbv.learning.train import train_method
    from sslnbv.studies.experiment import Experiment, run_experiment

    s1 = replace(get_scenario("s1"), camera=CameraIntrinsics(160, 120),
                 plants=tuple(toy_objs), folds=((toy_objs[0],),))
    init = {m: Path(train_method(TrainSpec(m, preset="tiny", samples=8), s1, tmp_path / m)[
        "checkpoint"]) for m in ("sslnbv", "pcnbv")}
    world = replace(get_scenario("rw"), camera=CameraIntrinsics(160, 120),
                    plants=tuple(toy_objs), folds=((toy_objs[1],), (toy_objs[0],)))
    with pytest.raises(ValueError, match="rw has folds 1-2"):
        run_experiment(Experiment("rw", "tiny", folds=(3,)), tmp_path / "rw", world)
    with pytest.raises(ValueError, match="init .* is a pcnbv network, not sslnbv"):
        run_experiment(Experiment("rw", "tiny", init=init["pcnbv"]), tmp_path / "rw", world)
    # the second fold (test plant toy_objs[0], which init never saw) instead of the first
    both = Experiment("rw", "tiny", init=init["sslnbv"], init_pcnbv=init["pcnbv"], folds=(2,))
    report = run_experiment(both, tmp_path / "rw", world)
    assert (tmp_path / "rw" / "fold2").is_dir() and not (tmp_path / "rw" / "fold1").exists()
    text = report.read_text()
    for planner in ("random", "predefined", "oracle", "sslnbv", "pcnbv"):
        assert f"| {planner} |" in text
    assert "None" not in text  # a threshold never reached reads "> 15"
    assert "Annotation efficiency (Fig. 11)" in text
    assert (tmp_path / "rw" / "dataset" / "views.json").is_file()
    finetuned = tmp_path / "rw" / "fold2"
    assert {p.name for p in finetuned.iterdir()} == {"sslnbv-finetuned", "pcnbv-finetuned"}
    for m in ("sslnbv", "pcnbv"):  # each fine-tuned from its own start network
        ckpt = load_checkpoint(finetuned / f"{m}-finetuned" / "checkpoint.pt")
        assert ckpt["provenance"]["init"] == str(init[m])
