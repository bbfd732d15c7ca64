"""Statistics of reconstruction curves (section 2.3.1): means, 95 % CIs, views to tau."""

from __future__ import annotations

import numpy as np
from scipy import stats


def mean_ci95(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and Student-t 95 % confidence interval along axis 0.

    Parameters
    ----------
    values : (n_runs, n_views) float

    Returns
    -------
    mean : (n_views,) float
    ci : (n_views, 2) float
        Lower and upper bounds; equal to the mean when there is a single run.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 2 or len(v) == 0:
        raise ValueError(f"need a (runs, views) array with at least one run, got {v.shape}")
    mean = v.mean(axis=0)
    if len(v) < 2:
        return mean, np.stack([mean, mean], axis=1)
    half = stats.t.ppf(0.975, len(v) - 1) * v.std(axis=0, ddof=1) / np.sqrt(len(v))
    return mean, np.stack([mean - half, mean + half], axis=1)


def views_to(mean_curve: np.ndarray, tau: float) -> int | None:
    """First view count (1-based) at which the mean ratio reaches ``tau``, or None."""
    hits = np.flatnonzero(np.asarray(mean_curve) >= tau - 1e-12)
    return int(hits[0] + 1) if len(hits) else None


def views_to_text(summary: dict, tau: float) -> str:
    """A summary's views to ``tau`` for reading: the count, or ``> n`` if never reached."""
    views = summary[f"views_to_{tau}"]
    return str(views) if views is not None else f"> {summary['views']}"


def area_under_curve(mean_curve: np.ndarray) -> float:
    """Mean of the curve over its views: 1.0 for a perfect reconstruction from view 1."""
    return float(np.mean(mean_curve))


def paired_test(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided p-value of a paired t-test between two planners' per-run values
    (same poses and start views); 1.0 where they never differ."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"paired runs must match: {a.shape} vs {b.shape}")
    diff = a - b
    if len(diff) < 2 or np.allclose(diff, diff[0]):
        return 1.0 if np.allclose(diff, 0) else 0.0
    return float(stats.ttest_rel(a, b).pvalue)


def paired_comparison(recon_a: np.ndarray, recon_b: np.ndarray) -> dict:
    """Planner A against planner B on the same cycles (row i of each is one episode).

    Returns the mean paired difference of each cycle's AUC (mean R over its views) and of
    its final R, each with the half-width of its 95 % CI and the two-sided p-value of a
    paired t-test (:func:`paired_test`).
    """
    a, b = np.asarray(recon_a, dtype=np.float64), np.asarray(recon_b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2:
        raise ValueError(f"paired curves must be two (runs, views) arrays of one shape, got "
                         f"{a.shape} and {b.shape}")
    out: dict[str, float] = {"n": float(len(a))}
    for key, x, y in (("auc", a.mean(1), b.mean(1)), ("final", a[:, -1], b[:, -1])):
        mean, ci = mean_ci95((x - y)[:, None])
        out[f"d_{key}"], out[f"d_{key}_ci95"] = float(mean[0]), float(ci[0, 1] - mean[0])
        out[f"p_{key}"] = paired_test(x, y)
    return out


def pad_curves(curves: list[list[float]], n: int | None = None) -> np.ndarray:
    """(runs, n) array of per-view curves that may end early (a cycle that stopped), each
    held at its last value to ``n`` views (default the longest): R and the distance
    travelled stay where the scan stopped.

    Raises
    ------
    ValueError
        For an empty curve or one longer than ``n``.
    """
    n = max((len(c) for c in curves), default=0) if n is None else n
    out = np.empty((len(curves), n))
    for i, c in enumerate(curves):
        if not 0 < len(c) <= n:
            raise ValueError(f"curve {i} has {len(c)} values, expected 1 to {n}")
        out[i, :len(c)], out[i, len(c):] = c, c[-1]
    return out


def summarize(recon: np.ndarray, plan_times_s: np.ndarray) -> dict:
    """The summary.json figures of one planner (docs/dataset-format.md).

    Parameters
    ----------
    recon : (n_runs, n_views) float
        R after each view of each cycle.
    plan_times_s : (k,) float
        Planning time of every planner decision (median, mean and sample std kept).
    """
    mean, ci = mean_ci95(recon)
    return {
        "views": int(recon.shape[1]),
        "repetitions": int(recon.shape[0]),
        "recon_ratio_mean": mean.round(6).tolist(),
        "recon_ratio_ci95": ci.round(6).tolist(),
        "views_to_0.8": views_to(mean, 0.8),
        "views_to_0.9": views_to(mean, 0.9),
        "final_recon_ratio": round(float(mean[-1]), 6),
        "auc": round(area_under_curve(mean), 6),
        "plan_time_s_median": float(np.median(plan_times_s)) if len(plan_times_s) else 0.0,
        "plan_time_s_mean": float(np.mean(plan_times_s)) if len(plan_times_s) else 0.0,
        "plan_time_s_std": float(np.std(plan_times_s, ddof=1)) if len(plan_times_s) > 1
        else 0.0,
    }


def summary_line(summary: dict) -> str:
    """Views to 0.8 and 0.9 and the final R of ``summary.json``, in one line."""
    return (f"views to 0.8 = {views_to_text(summary, 0.8)}, to 0.9 = "
            f"{views_to_text(summary, 0.9)}, final R = {summary['final_recon_ratio']:.3f}")
