"""The report tables of an experiment: Table 1 (IG-prediction time), the annotation
efficiency of Figs. 8 / 11, on summaries and results built by hand."""

from __future__ import annotations

import pytest

from sslnbv.studies.efficiency import efficiency_markdown, snapshot_iterations
from sslnbv.studies.experiment import timing_markdown

pytestmark = pytest.mark.slow  # starts Ray / ROS, trains or runs a study: make check skips it


def test_snapshots_fall_at_the_papers_ratios_of_a_off():
    # S1 of the paper: A_off = 8000 x 33; 9 % of it is where SSL-NBV matched PC-NBV
    assert 23_760 in snapshot_iterations(264_000)
    assert snapshot_iterations(792) == (16, 40, 71, 166, 396, 792)
    assert snapshot_iterations(10) == (1, 2, 5, 10)  # rounded, at least one iteration
    with pytest.raises(ValueError, match="A_off"):
        snapshot_iterations(0)


def _summary(label: str, mean: float, std: float) -> dict:
    return {"label": label, "plan_time_s_mean": mean, "plan_time_s_std": std,
            "repetitions": 5, "views": 10}


def test_table_1_gives_each_timed_planner_and_its_ratio_to_sslnbv():
    summaries = [_summary("random", 1e-5, 0.0), _summary("voxel-grid", 2.0, 0.1),
                 _summary("sslnbv", 0.004, 0.001), _summary("pcnbv", 0.004, 0.002)]
    lines = timing_markdown(summaries, "sslnbv")
    rows = {line.split(" | ")[1]: line.split(" | ")[2:] for line in lines
            if line.startswith(("| CPU", "| GPU"))}
    assert list(rows) == ["voxel-grid", "sslnbv", "pcnbv"]  # Random is no IG prediction
    assert rows["voxel-grid"] == ["2 ± 0.1", "45", "500 |"]
    assert rows["sslnbv"][2] == "1 |"
    assert not any("not run" in line for line in lines)


def _point(ratio: float, p: float) -> dict:
    return {"a_ssl": int(ratio * 1000), "ratio": ratio, "final": 0.9, "ci95": [0.88, 0.92],
            "d_final": 0.01, "d_final_ci95": 0.01, "p_final": p, "significant": p <= 0.05}


def test_efficiency_table_marks_the_first_ratio_without_a_difference():
    result = {"fold": 1, "a_off": 1000, "cycles": 50, "pcnbv": {"final": 0.91,
                                                                 "ci95": [0.9, 0.92]},
              "points": [_point(0.02, 0.001), _point(0.09, 0.3), _point(0.21, 0.6)],
              "first_similar": 0.09}
    lines = efficiency_markdown(result)
    marked = [line for line in lines if "first p > 0.05" in line]
    assert len(marked) == 1 and marked[0].startswith("| 0.090 | 90 |")
    assert any("stops at A_ssl = 210" in line for line in lines)
    result["points"].append(_point(1.0, 0.5))
    assert not any("stops" in line for line in efficiency_markdown(result))


def test_retime_runs_the_learned_planner_again_on_the_cpu(tmp_path, toy_objs):
    from dataclasses import replace

    from sslnbv.evaluation.crossval import evaluate_planner
    from sslnbv.geometry.camera import CameraIntrinsics
    from sslnbv.learning.config import TrainSpec
    from sslnbv.learning.train import train_method
    from sslnbv.studies.experiment import retime
    from sslnbv.world.scenarios import get_scenario

    world = replace(get_scenario("s1"), camera=CameraIntrinsics(160, 120),
                    plants=tuple(toy_objs), folds=((toy_objs[0],),))
    ckpt = train_method(TrainSpec(preset="tiny"), world, tmp_path / "run")["checkpoint"]
    first = [{**evaluate_planner(world, p, tmp_path / p, checkpoint=c, reps=2, workers=1),
              "label": p} for p, c in (("random", None), ("sslnbv", ckpt))]
    again = retime(world, first, tmp_path / "timing", "cpu", reps=1)
    assert [(s["label"], s["device"], s["repetitions"]) for s in again] == [
        ("sslnbv", "cpu", 1)]
    assert (tmp_path / "timing" / "sslnbv-cpu" / "runs.csv").is_file()
    with pytest.raises((RuntimeError, ValueError), match="nodevice"):  # reaches the planner
        retime(world, first, tmp_path / "timing", "nodevice", reps=1)
    rows = [line for line in timing_markdown(first + again, "sslnbv")
            if line.startswith("| CPU")]
    assert len(rows) == 2 and all(line.endswith("| 1 |") for line in rows)
