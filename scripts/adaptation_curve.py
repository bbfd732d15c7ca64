"""The committed learning curve the demo draws beside its live fine-tuning run.

    python scripts/adaptation_curve.py runs/adapt/eval/s2-fold1 0:start 250:ft-250 \
        500:ft-500 1000:ft-1000 2000:ft-2000 3000:ft-3000 4000:ft-4000 \
        --out src/sslnbv/studies/adaptation-s2-fold1.json

Each ``ITERATION:DIR`` is ``sslnbv evaluate`` of the network after ITERATION online motions
on S2 fold 1 (``scripts/adaptation.sh train 1 4000``, ``early 1`` and ``eval 1 ...``, the
settings of :func:`sslnbv.studies.demo.finetune_s2`), all on the same cycles of the test
pepper. Writes each point's AUC with its 95 % CI and its paired difference from the first
point (the start network) with p.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sslnbv.evaluation.compare import paired_curves
from sslnbv.evaluation.stats import mean_ci95, paired_comparison


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("root", type=Path, help="folder of the evaluations")
    ap.add_argument("points", nargs="+", help="ITERATION:DIR, the start network first")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    its, dirs = zip(*(p.split(":", 1) for p in args.points), strict=True)
    curves = paired_curves([args.root / d for d in dirs])
    summary = json.loads((args.root / dirs[0] / "summary.json").read_text())
    points = []
    for it, c in zip(its, curves, strict=True):
        mean, ci = mean_ci95(c.mean(axis=1, keepdims=True))
        paired = paired_comparison(c, curves[0])
        points.append({"iteration": int(it), "auc": round(float(mean[0]), 4),
                       "auc_ci95": round(float(ci[0, 1] - mean[0]), 4),
                       "d_auc": round(paired["d_auc"], 4),
                       "d_auc_ci95": round(paired["d_auc_ci95"], 4),
                       "p_auc": float(f"{paired['p_auc']:.2g}") if it != its[0] else None})
    out = {"scenario": summary["scenario"], "test_plants": summary["test_plants"],
           "cycles": len(curves[0]), "seed": summary["seed"],
           "made_by": "scripts/adaptation.sh (train 1 4000, early 1, eval 1 ...), then "
                      "scripts/adaptation_curve.py", "points": points}
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(points))


if __name__ == "__main__":
    main()
