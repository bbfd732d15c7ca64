"""Ship a trained network with the package: weights + model card in src/sslnbv/models.

    python scripts/ship_network.py NAME RUN/checkpoint.pt EVAL_DIR [BASELINE_EVAL_DIR ...]

EVAL_DIR is ``sslnbv evaluate`` of that checkpoint on plants it never saw: an S1 fold's
test plants (``s1-fold2``), or another scenario's (``rw-start-share``: trained on all of
T1-T10, tested on RW's RT1-RT3). The card's ``test_result`` holds its figures on those
cycles and its paired difference from each baseline evaluated on the same cycles
(``sslnbv compare --folds``). docs/results/labels.md and docs/results/rw.md give the
commands that made the shipped networks.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from sslnbv.evaluation.compare import comparison_rows
from sslnbv.learning.checkpoint import load_checkpoint
from sslnbv.learning.pretrained import export_network
from sslnbv.world.scenarios import get_scenario

COMMIT_OF_RUNS = "76a9c90"
"""The code the shipped runs trained with, for checkpoints that predate provenance."""


def main(name: str, checkpoint: str, eval_dir: str, *baselines: str) -> None:
    dirs = [Path(eval_dir), *map(Path, baselines)]
    tested = json.loads((dirs[0] / "summary.json").read_text())
    rows = comparison_rows(dirs, folds=tested["folds"])  # the network's own test cycles
    ours = rows[0]["summary"]
    result = {"scenario": tested["scenario"], "folds": tested["folds"],
              "cycles": ours["repetitions"], "views_to_0.8": ours["views_to_0.8"],
              "views_to_0.9": ours["views_to_0.9"], "auc": ours["auc"],
              "recon_ratio_mean": ours["recon_ratio_mean"],
              "against": {row["name"]: {k: float(f"{v:.4g}") for k, v in row["paired"].items()}
                          for row in rows[1:]}}
    ckpt = load_checkpoint(checkpoint)
    card = {"network": "fast", "test_result": result,
            "test_plants": sorted({p for plants in tested["test_plants"] for p in plants}),
            "commit": ckpt.get("provenance", {}).get("commit") or COMMIT_OF_RUNS}
    if "plants" not in ckpt.get("provenance", {}):  # an S1 run that predates provenance
        fold = int(name.split("fold")[1].split("-")[0])
        card |= {"scenario": "s1", "fold": fold,
                 "training_plants": list(get_scenario("s1").training_plants(fold))}
    print(export_network(checkpoint, name, card))


if __name__ == "__main__":
    main(*sys.argv[1:])
