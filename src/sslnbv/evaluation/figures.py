"""Figures: Fig. 7-style reconstruction-ratio curves with their 95 % CI bands."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_recon_curves(summaries: list[dict], path: Path, title: str | None = None) -> Path:
    """One PNG with every planner's mean R per view and its CI band.

    ``summaries`` are ``summary.json`` objects (``planner``, ``recon_ratio_mean``,
    ``recon_ratio_ci95``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    _recon_axes(ax, summaries, "views")
    scen = summaries[0].get("scenario", "") if summaries else ""
    where = f" ({scen.upper()})" if scen else ""
    ax.set_title(title or f"Reconstruction ratio{where}, mean and 95 % CI")
    return _save(fig, path)


def plot_recon_and_distance(summaries: list[dict], path: Path, title: str | None = None) -> Path:
    """Two panels: mean R against views (left) and against the mean distance the camera
    travelled by then (right, ``distance_m_mean_per_view``; ours, section 4.2)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (by_views, by_distance) = plt.subplots(1, 2, figsize=(11.0, 4.2), dpi=120,
                                                sharey=True)
    _recon_axes(by_views, summaries, "views")
    _recon_axes(by_distance, summaries, "distance")
    by_views.set_title("against views")
    by_distance.set_title("against distance travelled")
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def _recon_axes(ax, summaries: list[dict], x: str) -> None:
    """Each summary's mean R and CI band against ``x``: ``"views"`` or ``"distance"``."""
    for s in summaries:
        mean = np.asarray(s["recon_ratio_mean"])
        ci = np.asarray(s["recon_ratio_ci95"])
        xs = (np.arange(1, len(mean) + 1) if x == "views"
              else np.asarray(s["distance_m_mean_per_view"]))
        label = s.get("label") or s["planner"]
        (line,) = ax.plot(xs, mean, marker="o", ms=3, label=label)
        ax.fill_between(xs, ci[:, 0], ci[:, 1], color=line.get_color(), alpha=0.2)
    for tau in (0.8, 0.9):
        ax.axhline(tau, color="grey", lw=0.6, ls="--")
    ax.set_xlabel("number of views" if x == "views" else "mean distance travelled (m)")
    ax.set_ylabel("reconstruction ratio R")
    ax.set_ylim(0, 1.0)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
