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
    for s in summaries:
        mean = np.asarray(s["recon_ratio_mean"])
        ci = np.asarray(s["recon_ratio_ci95"])
        views = np.arange(1, len(mean) + 1)
        label = s.get("label") or s["planner"]
        (line,) = ax.plot(views, mean, marker="o", ms=3, label=label)
        ax.fill_between(views, ci[:, 0], ci[:, 1], color=line.get_color(), alpha=0.2)
    for tau in (0.8, 0.9):
        ax.axhline(tau, color="grey", lw=0.6, ls="--")
    ax.set_xlabel("number of views")
    ax.set_ylabel("reconstruction ratio R")
    ax.set_ylim(0, 1.0)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    scen = summaries[0].get("scenario", "") if summaries else ""
    ax.set_title(title or f"Reconstruction ratio ({scen.upper()}), mean and 95 % CI")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
