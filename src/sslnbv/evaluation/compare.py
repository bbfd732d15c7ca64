"""Paired comparison of ``sslnbv evaluate`` results: one table, significance included.

Every planner of a table must have met the same cycles (``evaluate`` with one seed draws
episodes from ``(seed, fold, rep)`` only), so differences are tested per cycle with a
paired t-test (:func:`~sslnbv.evaluation.stats.paired_comparison`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sslnbv.evaluation.crossval import load_summaries
from sslnbv.evaluation.harness import read_runs_csv
from sslnbv.evaluation.stats import paired_comparison, summarize, views_to_text

REPORT_VIEWS = (2, 4, 6, 10)
"""Views at which a table reads R."""


def paired_curves(dirs: list[Path], folds: list[int] | None = None) -> list[np.ndarray]:
    """The (cycles, views) R curves of each result directory, rows in one episode order;
    ``folds``: only those folds' cycles.

    Raises
    ------
    ValueError
        If the directories did not run the same episodes (of ``folds``).
    """
    runs = [{k: c for k, c in read_runs_csv(Path(d) / "runs.csv").items()
             if folds is None or k[0] in folds} for d in dirs]
    keys = sorted(runs[0])
    if not keys:
        raise ValueError(f"{dirs[0]} has no cycles of folds {folds}")
    for d, r in zip(dirs, runs, strict=True):
        if sorted(r) != keys:
            raise ValueError(f"{d} ran other cycles than {dirs[0]}: compare results of one "
                             f"scenario, folds, reps and seed")
    return [np.array([r[k] for k in keys]) for r in runs]


def comparison_rows(dirs: list[Path], names: list[str] | None = None,
                    against: int = 0, folds: list[int] | None = None) -> list[dict]:
    """One row per result directory: its curve figures (over ``folds``' cycles, default
    all) and its paired difference from ``dirs[against]`` (AUC and final R, 95 % CI
    half-width and p)."""
    curves = paired_curves(dirs, folds)
    names = names or [s.get("label") or s["planner"] for s in load_summaries(dirs)]
    rows = []
    for name, c in zip(names, curves, strict=True):
        rows.append({"name": name, "summary": summarize(c, np.zeros(0)),
                     "paired": None if c is curves[against]
                     else paired_comparison(curves[against], c)})
    return rows


def comparison_markdown(rows: list[dict], against_name: str,
                        columns: tuple[str, ...] = ()) -> str:
    """A markdown table of :func:`comparison_rows` (differences: ``against`` minus row);
    ``columns``: keys of the rows shown first (a sweep's scenario, seed, ...)."""
    views = "/".join(str(v) for v in REPORT_VIEWS)
    lines = [f"| {''.join(f'{c} | ' for c in columns)}planner | R after {views} views | "
             f"views to 0.8 / 0.9 | AUC | {against_name} - planner: AUC (95 % CI), p | "
             f"R(final), p |", "|---" * (6 + len(columns)) + "|"]
    for row in rows:
        lead = "".join(f"{row[c]} | " for c in columns)
        s, p = row["summary"], row["paired"]
        r = s["recon_ratio_mean"]
        at = " / ".join(f"{r[v - 1]:.3f}" for v in REPORT_VIEWS if v <= len(r))
        diff = ("(reference)", "") if p is None else (
            f"{p['d_auc']:+.3f} ± {p['d_auc_ci95']:.3f}, p = {p['p_auc']:.2g}",
            f"{p['d_final']:+.3f}, p = {p['p_final']:.2g}")
        lines.append(f"| {lead}{row['name']} | {at} | {views_to_text(s, 0.8)} / "
                     f"{views_to_text(s, 0.9)} | {s['auc']:.3f} | {diff[0]} | {diff[1]} |")
    return "\n".join(lines) + "\n\nDifferences are paired over the same cycles; p: two-sided " \
        "paired t-test.\n"
