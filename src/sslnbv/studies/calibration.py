"""How hard the built-in plants are: Random vs Oracle on S1 per plant class.

NBV only matters where plants occlude themselves; this report checks the built-in
tomatoes against the difficulty the paper's plants showed (section 3.1: Random needed 7
views for R = 0.8 and 10 for 0.9).
"""

from __future__ import annotations

from sslnbv.env.factory import CycleFactory
from sslnbv.evaluation.harness import plan_episodes, run_episodes, summary_of
from sslnbv.evaluation.stats import views_to_text
from sslnbv.progress import progress_bar
from sslnbv.studies.config import Calibration
from sslnbv.world.scenarios import Scenario, get_scenario

CLASSES = {"A": tuple(f"T{i}" for i in range(1, 6)), "B": tuple(f"T{i}" for i in range(6, 11))}
PLANNERS = ("random", "oracle")


def calibrate_plants(calibration: Calibration | None = None,
                     scenario: Scenario | None = None) -> dict:
    """Random and Oracle curves per class, and whether the difficulty targets hold."""
    scen = scenario or get_scenario("s1")
    calibration = calibration or Calibration()
    reps, seed, workers = calibration.reps, calibration.seed, calibration.workers or None
    report: dict = {"scenario": scen.name, "reps_per_class": reps, "classes": {}}
    with progress_bar("calibrating", len(CLASSES) * len(PLANNERS) * reps) as progress:
        for cls, plants in CLASSES.items():
            factory = CycleFactory(scen, plants)
            episodes = plan_episodes(scen, {1: plants}, reps, seed)
            report["classes"][cls] = {
                p: _figures(summary_of(run_episodes(factory, p, episodes, None, workers,
                                                    progress), scen.name, p))
                for p in PLANNERS}
    report["targets"] = targets(report["classes"])
    return report


def _figures(summary: dict) -> dict:
    keys = ("views", "views_to_0.8", "views_to_0.9", "final_recon_ratio", "auc",
            "recon_ratio_mean")
    return {k: summary[k] for k in keys}


def targets(classes: dict) -> dict:
    """The calibration targets: Random slow (>= 8 views to 0.9, R(10) <= 0.96), the Oracle
    >= 3 views sooner to 0.9, and class B harder than class A (lower Random AUC)."""
    never = 99  # a curve that never reaches tau counts as slower than any view count
    out = {}
    for cls, figs in classes.items():
        rnd, orc = figs["random"], figs["oracle"]
        r9, o9 = rnd["views_to_0.9"] or never, orc["views_to_0.9"] or never
        out[cls] = {"random_views_to_0.9_ge_8": r9 >= 8,
                    "random_final_le_0.96": rnd["final_recon_ratio"] <= 0.96,
                    "oracle_3_views_sooner": r9 - o9 >= 3}
    if {"A", "B"} <= set(classes):
        out["B_harder_than_A"] = classes["B"]["random"]["auc"] < classes["A"]["random"]["auc"]
    return out


def calibration_table(report: dict):
    """A Rich table of the calibration report."""
    from rich.table import Table

    table = Table(title=f"Plant difficulty on {report['scenario'].upper()} "
                        f"({report['reps_per_class']} cycles per class)")
    for col in ("class", "planner", "views to 0.8", "views to 0.9", "R(n)", "AUC"):
        table.add_column(col)
    for cls, figs in report["classes"].items():
        for planner, f in figs.items():
            table.add_row(cls, planner, views_to_text(f, 0.8), views_to_text(f, 0.9),
                          f"{f['final_recon_ratio']:.3f}", f"{f['auc']:.3f}")
    return table
