"""A learned planner's AUC against its training iterations, beside reference planners.

    python scripts/learning_curve.py OUT.png "T:DIR:SERIES" ... --ref "DIR:NAME" ...

Each ``T:DIR:SERIES`` is an ``sslnbv evaluate`` result (a ``{fold}`` pattern allowed, as
in ``sslnbv compare``) of a network trained T iterations; points of one SERIES are joined.
Each ``--ref DIR:NAME`` is a horizontal line (a planner that does not train). Every
directory must hold the same cycles; the bars are the 95 % CI of the mean per-cycle AUC.
docs/results/labels.md gives the command that drew its figure.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sslnbv.evaluation.compare import paired_curves  # noqa: E402
from sslnbv.evaluation.stats import mean_ci95  # noqa: E402


def main(out: str, *args: str) -> None:
    points = [a.split(":", 2) for a in args if not a.startswith("--ref=")]
    refs = [a.removeprefix("--ref=").split(":", 1) for a in args if a.startswith("--ref=")]
    dirs = [Path(d) for _, d, _ in points] + [Path(d) for d, _ in refs]
    aucs = [c.mean(axis=1) for c in paired_curves(dirs)]  # per-cycle AUC (mean R)
    stats = [mean_ci95(a[:, None]) for a in aucs]
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    for series in dict.fromkeys(s for _, _, s in points):
        idx = [i for i, p in enumerate(points) if p[2] == series]
        t = [int(points[i][0]) for i in idx]
        mean = [float(stats[i][0][0]) for i in idx]
        half = [float(stats[i][0][0] - stats[i][1][0][0]) for i in idx]
        ax.errorbar(t, mean, yerr=half, marker="o", capsize=3, label=series)
    for j, (_, name) in enumerate(refs):
        ax.axhline(float(stats[len(points) + j][0][0]), ls="--", lw=1, color=f"C{j + 3}",
                   label=name)
    ax.set_xlabel("training iterations T (robot motions, A_ssl)")
    ax.set_ylabel(f"AUC (mean R over the views), {len(aucs[0])} cycles")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out)
    print(out, [round(float(np.mean(a)), 4) for a in aucs])


if __name__ == "__main__":
    main(*sys.argv[1:])
