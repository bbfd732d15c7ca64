"""Statistics on known inputs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats as sps

from sslnbv.evaluation.stats import (
    mean_ci95,
    paired_test,
    summarize,
    views_to,
    views_to_text,
)


def test_mean_ci95_known_values():
    values = np.array([[0.1, 0.5], [0.3, 0.7], [0.5, 0.9]])
    mean, ci = mean_ci95(values)
    np.testing.assert_allclose(mean, [0.3, 0.7])
    half = sps.t.ppf(0.975, 2) * 0.2 / np.sqrt(3)
    np.testing.assert_allclose(ci[:, 1] - mean, [half, half])


def test_views_to_threshold():
    curve = np.array([0.5, 0.79, 0.8, 0.95])
    assert views_to(curve, 0.8) == 3
    assert views_to(curve, 0.9) == 4
    assert views_to(curve, 0.99) is None
    summary = {"views": 4, "views_to_0.8": 3, "views_to_0.9": None}
    assert (views_to_text(summary, 0.8), views_to_text(summary, 0.9)) == ("3", "> 4")


def test_paired_test_detects_a_consistent_difference():
    rng = np.random.default_rng(0)
    a = rng.random(30)
    assert paired_test(a + 0.05 + 0.001 * rng.random(30), a) < 1e-6
    assert paired_test(a, a) == 1.0


def test_summarize_contract_keys():
    recon = np.array([[0.5, 0.85, 0.92], [0.6, 0.8, 0.9]])
    s = summarize(recon, np.array([0.01, 0.03]))
    assert s["views_to_0.8"] == 2 and s["views_to_0.9"] == 3
    assert s["final_recon_ratio"] == pytest.approx(0.91)
    assert s["plan_time_s_median"] == pytest.approx(0.02)
    assert len(s["recon_ratio_ci95"]) == 3


def test_calibration_targets_on_known_curves():
    from sslnbv.studies.calibration import targets

    def figs(v9, final, auc):
        return {"views_to_0.9": v9, "final_recon_ratio": final, "auc": auc}

    classes = {"A": {"random": figs(8, 0.95, 0.80), "oracle": figs(5, 0.98, 0.85)},
               "B": {"random": figs(None, 0.88, 0.70), "oracle": figs(7, 0.93, 0.80)}}
    t = targets(classes)
    assert t["A"] == {"random_views_to_0.9_ge_8": True, "random_final_le_0.96": True,
                      "oracle_3_views_sooner": True}
    assert t["B"]["random_views_to_0.9_ge_8"] and t["B"]["oracle_3_views_sooner"]
    assert t["B_harder_than_A"]
    classes["A"]["oracle"] = figs(6, 0.98, 0.85)
    assert not targets(classes)["A"]["oracle_3_views_sooner"]


def test_runs_csv_round_trip_for_paired_comparisons(tmp_path):
    from sslnbv.evaluation.harness import CycleRecord, Episode, read_runs_csv, write_runs_csv

    records = [CycleRecord(Episode(1, r, "T3", "p", 0, r), [0, 5], [1.0, 0.4], [0.3, 0.5 + r / 10],
                           [0.01], [1.0, 0.4]) for r in range(2)]
    write_runs_csv(tmp_path / "runs.csv", records)
    assert read_runs_csv(tmp_path / "runs.csv") == {(1, 0): [0.3, 0.5], (1, 1): [0.3, 0.6]}


def test_travel_counts_views_of_cycles_that_stopped(tmp_path):
    from sslnbv.evaluation.compare import travel
    from sslnbv.evaluation.harness import CycleRecord, Episode, write_runs_csv

    def record(rep, distances):
        n = len(distances)
        return CycleRecord(Episode(1, rep, "T3", "p", 0, rep), list(range(n)), [0.5] * n,
                           [0.3] * n, [0.0] * n, [0.5] * n, distances, n_views=4)

    for name, second in (("full", [0.0, 1.0, 2.0, 3.0]), ("stopped", [0.0, 2.0])):
        (tmp_path / name).mkdir()
        write_runs_csv(tmp_path / name / "runs.csv",
                       [record(0, [0.0, 1.0, 1.5, 2.0]), record(1, second)])
    full, stopped = travel([tmp_path / "full", tmp_path / "stopped"])
    assert full["views_used"] == 4.0 and stopped["views_used"] == 3.0
    assert full["distance_m"] == 2.5 and stopped["distance_m"] == 2.0
    assert stopped["distance_m_mean_per_view"] == [0.0, 1.5, 1.75, 2.0]


def test_paired_comparison_known_answer():
    from sslnbv.evaluation.stats import paired_comparison

    base = np.array([[0.3, 0.5, 0.7], [0.3, 0.6, 0.8], [0.2, 0.4, 0.6], [0.3, 0.5, 0.9]])
    better = base + np.array([[0, 0.1, 0.1], [0, 0.1, 0.0], [0, 0.2, 0.1], [0, 0.1, 0.1]])
    c = paired_comparison(better, base)
    assert c["n"] == 4
    assert c["d_auc"] == pytest.approx(np.mean([0.2, 0.1, 0.3, 0.2]) / 3)
    assert c["d_final"] == pytest.approx(0.075)
    assert 0 < c["p_auc"] < 0.05 and c["d_auc_ci95"] > 0
    assert paired_comparison(base, base)["p_auc"] == 1.0
    with pytest.raises(ValueError, match="one shape"):
        paired_comparison(base, base[:2])


def test_compare_command_pairs_two_evaluations(tmp_path, small_s1):
    from dataclasses import replace

    from sslnbv.evaluation.crossval import evaluate_planner
    from test_cli import invoke

    world = replace(small_s1, n_views=4)  # the command reads results: small ones will do
    dirs = []
    for planner in ("oracle", "random"):
        d = tmp_path / planner
        evaluate_planner(world, planner, d, plants=("toy",), reps=3, workers=1)
        dirs.append(d)
    code, out = invoke("compare", *dirs, "--out", tmp_path / "t.md")
    assert code == 0, out
    table = (tmp_path / "t.md").read_text()
    assert "| oracle |" in table and "(reference)" in table and "p = " in table
    code, out = invoke("compare", *dirs, "--names", "best, by coverage", "--names", "dice")
    assert code == 0 and "| best, by coverage |" in out and "| dice |" in out, out
    code, out = invoke("compare", *dirs, "--names", "best,dice")
    assert code == 0 and "| best |" in out and "| dice |" in out, out
    code, out = invoke("compare", *dirs, "--names", "a,b,c")
    assert code == 2 and "3 names for 2 directories" in out
    other = tmp_path / "other"
    evaluate_planner(world, "random", other, plants=("toy",), reps=2, workers=1)
    code, out = invoke("compare", dirs[0], other)
    assert code == 2 and "other cycles" in out
    code, out = invoke("compare", *dirs, "--folds", "2")
    assert code == 2 and "no cycles of folds [2]" in out


def test_per_fold_directories_compare_as_one_k_fold_result(tmp_path):
    """'f{fold}' reads fold K's cycles from fK only (f2 also ran a fold-1 cycle, ignored):
    the pattern equals the one 2-fold evaluation of the same cycles."""
    import json

    from sslnbv.evaluation.compare import comparison_rows
    from sslnbv.evaluation.harness import CycleRecord, Episode, write_runs_csv

    def record(fold, rep, final):
        return CycleRecord(Episode(fold, rep, "T3", "p", 0, rep), [0, 5], [1.0, 0.4],
                           [0.3, final], [0.01], [1.0, 0.4])

    cycles = {(f, r): 0.5 + f / 10 + r / 20 for f in (1, 2) for r in range(3)}
    layout = {"all": list(cycles), "f1": [(1, r) for r in range(3)],
              "f2": [(2, r) for r in range(3)] + [(1, 0)]}
    for name, keys in layout.items():
        (tmp_path / name).mkdir()
        final = {k: cycles[k] + (0.3 if name == "f2" and k[0] == 1 else 0) for k in keys}
        write_runs_csv(tmp_path / name / "runs.csv", [record(*k, final[k]) for k in keys])
        (tmp_path / name / "summary.json").write_text(json.dumps({"planner": name}))
    rows = comparison_rows([tmp_path / "all", tmp_path / "f{fold}"])
    assert [r["name"] for r in rows] == ["all", "f1"]
    assert rows[1]["paired"]["n"] == 6 and rows[1]["paired"]["d_auc"] == 0.0
    assert comparison_rows([tmp_path / "all", tmp_path / "f{fold}"], folds=[2])[1][
        "paired"]["n"] == 3
    with pytest.raises(FileNotFoundError, match="no directory matches"):
        comparison_rows([tmp_path / "all", tmp_path / "g{fold}"])
    (tmp_path / "f3").mkdir()  # an evaluation still running: no runs.csv yet
    assert comparison_rows([tmp_path / "all", tmp_path / "f{fold}"], folds=[1, 2])[1][
        "paired"]["n"] == 6
    with pytest.raises(FileNotFoundError, match="runs.csv"):
        comparison_rows([tmp_path / "all", tmp_path / "f{fold}"])


def test_calibration_table_reads_a_threshold_not_reached_as_more_than_n():
    from rich.console import Console

    from sslnbv.studies.calibration import calibration_table

    figs = {"views": 10, "views_to_0.8": 6, "views_to_0.9": None, "final_recon_ratio": 0.88,
            "auc": 0.7, "recon_ratio_mean": [0.5] * 10}
    report = {"scenario": "s1", "reps_per_class": 2, "classes": {"A": {"random": figs}}}
    console = Console(width=120, record=True)
    console.print(calibration_table(report))
    text = console.export_text()
    assert "> 10" in text and "None" not in text
