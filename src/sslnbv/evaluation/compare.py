"""Paired comparison of ``sslnbv evaluate`` results: one table, significance included.

Every planner of a table must have met the same cycles (``evaluate`` with one seed draws
episodes from ``(seed, fold, rep)`` only), so differences are tested per cycle with a
paired t-test (:func:`~sslnbv.evaluation.stats.paired_comparison`).

A directory whose path holds ``{fold}`` stands for one evaluation per fold, as separate
training runs give them (``runs/f{fold}-sslnbv``: fold K's cycles are read from
``runs/fK-sslnbv``), so they compare as one K-fold result.
"""

from __future__ import annotations

import glob
import json
import re
from pathlib import Path

import numpy as np

from sslnbv.evaluation.harness import read_runs_csv
from sslnbv.evaluation.protocol import Comparison
from sslnbv.evaluation.stats import (
    pad_curves,
    paired_comparison,
    paired_test,
    summarize,
    views_to_text,
)

REPORT_VIEWS = (2, 4, 6, 10)
"""Views at which a table reads R."""


FOLD_FIELD = "{fold}"


def fold_dirs(pattern: Path | str) -> dict[int, Path]:
    """The existing directories of a ``{fold}`` pattern, by fold; ``{0: dir}`` for a
    plain directory."""
    text = str(pattern)
    if FOLD_FIELD not in text:
        return {0: Path(text)}
    head, tail = (re.escape(part) for part in text.split(FOLD_FIELD, 1))
    found = {int(m.group(1)): Path(p) for p in glob.glob(text.replace(FOLD_FIELD, "*"))
             if (m := re.fullmatch(f"{head}([0-9]+){tail}", p))}
    if not found:
        raise FileNotFoundError(f"no directory matches {text} (a fold number in place of "
                                f"{FOLD_FIELD})")
    return dict(sorted(found.items()))


def first_fold_dir(pattern: Path | str) -> Path:
    """One directory of ``pattern`` (its lowest fold's), for what every fold's evaluation
    shares: its ``summary.json`` planner, label and scenario."""
    return next(iter(fold_dirs(pattern).values()))


def read_runs(d: Path | str, column: str = "recon_ratio", folds: list[int] | None = None
              ) -> dict[tuple[int, int], list[float]]:
    """:func:`read_runs_csv` of a result directory, or of each fold's directory of a
    ``{fold}`` pattern, each giving its own fold's cycles; ``folds``: only those folds'
    cycles (a pattern's other folds are not read, so they may still be running)."""
    runs = {}
    for fold, path in fold_dirs(d).items():
        if fold and folds is not None and fold not in folds:
            continue
        runs.update({k: c for k, c in read_runs_csv(path / "runs.csv", column).items()
                     if fold in (0, k[0]) and (folds is None or k[0] in folds)})
    return runs


def paired_runs(dirs: list[Path], folds: list[int] | None = None,
                column: str = "recon_ratio") -> list[list[list[float]]]:
    """The per-view curves of a ``runs.csv`` column (default R) of each result directory,
    in one episode order; ``folds``: only those folds' cycles. A cycle that stopped early
    gives a shorter curve.

    Raises
    ------
    ValueError
        If the directories did not run the same episodes (of ``folds``).
    """
    runs = [read_runs(d, column, folds) for d in dirs]
    keys = sorted(runs[0])
    if not keys:
        raise ValueError(f"{dirs[0]} has no cycles of folds {folds}")
    for d, r in zip(dirs, runs, strict=True):
        if sorted(r) != keys:
            raise ValueError(f"{d} ran other cycles than {dirs[0]}: compare results of one "
                             f"scenario, folds, reps and seed")
    return [[r[k] for k in keys] for r in runs]


def paired_curves(dirs: list[Path], folds: list[int] | None = None,
                  column: str = "recon_ratio") -> list[np.ndarray]:
    """:func:`paired_runs` as (cycles, views) arrays; cycles that stopped early are held
    at their last value to the longest cycle's views."""
    return _pad_together(paired_runs(dirs, folds, column))


def _pad_together(runs: list[list[list[float]]]) -> list[np.ndarray]:
    n = max(len(c) for r in runs for c in r)
    return [pad_curves(r, n) for r in runs]


def travel(dirs: list[Path], folds: list[int] | None = None, against: int = 0
           ) -> list[dict] | None:
    """Each directory's mean views used and distance travelled (m) per cycle, the mean
    distance after each view, and the p-value of its distances paired with
    ``dirs[against]``'s (:func:`paired_test`); None where a ``runs.csv`` predates the
    ``distance_m`` column."""
    try:
        runs = paired_runs(dirs, folds, "distance_m")
    except ValueError:
        return None
    curves = _pad_together(runs)
    return [{"views_used": float(np.mean([len(c) for c in r])),
             "distance_m": float(d[:, -1].mean()),
             "distance_m_mean_per_view": d.mean(axis=0).tolist(),
             "p_distance": paired_test(curves[against][:, -1], d[:, -1])}
            for r, d in zip(runs, curves, strict=True)]


def comparison_rows(dirs: list[Path], names: list[str] | None = None,
                    against: int = 0, folds: list[int] | None = None,
                    column: str = "recon_ratio") -> list[dict]:
    """One row per result directory: its curve figures (over ``folds``' cycles, default
    all) and its paired difference from ``dirs[against]`` (AUC and final R, 95 % CI
    half-width and p), and its travel (:func:`travel`).

    ``column`` compares another curve of ``runs.csv`` instead of R, over the cycles where
    it has values in every directory (an organ's R, ``recon_ratio_fruit``: the cycles
    whose plant has fruit); travel is then left out. Where every directory evaluated
    the same target organ (``summary.json``'s ``target``), each row of R also holds
    ``target``: that organ's R compared the same way, over the cycles that have it.
    """
    from sslnbv.evaluation.crossval import load_summaries  # torch: not for the CLI's start

    summaries = load_summaries([first_fold_dir(d) for d in dirs])
    names = names or [s.get("label") or s["planner"] for s in summaries]
    rows = _rows(dirs, names, against, folds, column)
    targets = {s.get("target") for s in summaries}
    if column == "recon_ratio" and len(targets) == 1 and None not in targets:
        organ = str(targets.pop())
        for row, target in zip(rows, _rows(dirs, names, against, folds,
                                           f"recon_ratio_{organ}"), strict=True):
            row["target"] = {"organ": organ, **target}
    return rows


def _rows(dirs: list[Path], names: list[str], against: int, folds: list[int] | None,
          column: str) -> list[dict]:
    """The rows of :func:`comparison_rows` without their target organ's."""
    curves = paired_curves(dirs, folds, column)
    found = travel(dirs, folds, against) if column == "recon_ratio" else None
    if column != "recon_ratio":
        known = ~np.any([np.isnan(c).any(axis=1) for c in curves], axis=0)
        if not known.any():
            raise ValueError(f"no cycle has values of {column} in every directory")
        curves = [c[known] for c in curves]
    moves: list[dict | None] = [None] * len(dirs) if found is None else list(found)
    rows = []
    for name, c, move in zip(names, curves, moves, strict=True):
        rows.append({"name": name, "summary": summarize(c, np.zeros(0)), "travel": move,
                     "paired": None if c is curves[against]
                     else paired_comparison(curves[against], c)})
    return rows


def comparison_markdown(rows: list[dict], against_name: str, what: str = "R",
                        columns: tuple[str, ...] = ()) -> str:
    """A markdown table of :func:`comparison_rows` (differences: ``against`` minus row);
    ``what`` names the compared curve, ``columns``: keys of the rows shown first (a
    sweep's scenario, seed, ...)."""
    views = "/".join(str(v) for v in REPORT_VIEWS)
    organ = rows[0]["target"]["organ"] if rows and rows[0].get("target") else None
    more = "" if organ is None else (f" {organ}: views to 0.8 / 0.9, AUC | {against_name} - "
                                     f"planner: {organ} AUC, p |")
    lines = [f"| {''.join(f'{c} | ' for c in columns)}planner | {what} after {views} views | "
             f"views to 0.8 / 0.9 | AUC | {against_name} - planner: AUC (95 % CI), p | "
             f"R(final), p | views used, distance (m), p |{more}",
             "|---" * (7 + len(columns) + (organ is not None) * 2) + "|"]
    for row in rows:
        lead = "".join(f"{row[c]} | " for c in columns)
        s, p, move = row["summary"], row["paired"], row.get("travel")
        r = s["recon_ratio_mean"]
        at = " / ".join(f"{r[v - 1]:.3f}" for v in REPORT_VIEWS if v <= len(r))
        diff = ("(reference)", "") if p is None else (
            f"{p['d_auc']:+.3f} ± {p['d_auc_ci95']:.3f}, p = {p['p_auc']:.2g}",
            f"{p['d_final']:+.3f}, p = {p['p_final']:.2g}")
        used = "-" if move is None else f"{move['views_used']:.1f}, {move['distance_m']:.2f}" + (
            "" if p is None else f", p = {move['p_distance']:.2g}")
        lines.append(f"| {lead}{row['name']} | {at} | {views_to_text(s, 0.8)} / "
                     f"{views_to_text(s, 0.9)} | {s['auc']:.3f} | {diff[0]} | {diff[1]} | "
                     f"{used} |" + (_target_cells(row["target"]) if organ else ""))
    return "\n".join(lines) + "\n\nDifferences are paired over the same cycles; p: two-sided " \
        "paired t-test.\n"


def _target_cells(target: dict) -> str:
    """The target organ's cells of a row: views to 0.8 / 0.9 and AUC, paired AUC and p."""
    s, p = target["summary"], target["paired"]
    paired = "(reference)" if p is None else f"{p['d_auc']:+.3f}, p = {p['p_auc']:.2g}"
    return (f" {views_to_text(s, 0.8)} / {views_to_text(s, 0.9)}, {s['auc']:.3f} "
            f"({s['repetitions']} cycles) | {paired} |")


def plot_comparison(rows: list[dict], first_dir: Path, out: Path, title: str | None = None,
                    distance: bool = False, column: str = "recon_ratio") -> Path:
    """Fig. 7 of :func:`comparison_rows`' ``rows`` in ``out``: R against views, and with
    ``distance`` also against the camera's travel; ``column``: another runs.csv curve."""
    from sslnbv.evaluation.figures import plot_recon_and_distance, plot_recon_curves

    if distance and column != "recon_ratio":
        raise ValueError("the distance figure plots R itself; plot another column alone")
    if distance and any(r["travel"] is None for r in rows):
        raise ValueError("the distance figure needs runs.csv files with a distance_m column: "
                         "evaluate again with this sslnbv")
    if title is None and column != "recon_ratio":
        title = f"{column}, mean and 95 % CI over the cycles that have it"
    summary = first_fold_dir(first_dir) / "summary.json"
    scenario = json.loads(summary.read_text()).get("scenario", "") if summary.is_file() else ""
    summaries = [{**r["summary"], **(r["travel"] or {}), "label": r["name"],
                  "scenario": scenario} for r in rows]
    return (plot_recon_and_distance if distance else plot_recon_curves)(summaries, out, title)


def compare_results(comparison: Comparison) -> list[dict]:
    """:func:`comparison_rows` of ``comparison``'s directories (``sslnbv compare``,
    ``sslnbv plot``)."""
    c = comparison
    return comparison_rows([Path(d) for d in c.dirs], list(c.names) or None, c.against,
                           list(c.folds or ()) or None, c.column)


def comparison_table(comparison: Comparison) -> str:
    """:func:`comparison_markdown` of :func:`compare_results`, against the directory
    ``comparison.against``."""
    rows = compare_results(comparison)
    what = "R" if comparison.column == "recon_ratio" else comparison.column
    return comparison_markdown(rows, rows[comparison.against]["name"], what)
