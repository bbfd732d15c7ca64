"""Ship a trained S1 network with the package: weights + model card in src/sslnbv/models.

    python scripts/ship_network.py NAME RUN/checkpoint.pt EVAL_DIR [BASELINE_EVAL_DIR ...]

EVAL_DIR is ``sslnbv evaluate`` of that checkpoint on its fold's test plants (NAME says
the fold: ``s1-fold2``); the card's ``test_result`` holds its figures on that fold's
cycles and its paired difference from each baseline evaluated on the same cycles
(``sslnbv compare --folds K``). docs/results/labels.md gives the commands that
made the shipped networks.
"""

from __future__ import annotations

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
    fold = int(name.split("fold")[1].split("-")[0])
    rows = comparison_rows(dirs, folds=[fold])  # the fold's own test cycles
    ours = rows[0]["summary"]
    result = {"cycles": ours["repetitions"], "views_to_0.8": ours["views_to_0.8"],
              "views_to_0.9": ours["views_to_0.9"], "auc": ours["auc"],
              "recon_ratio_mean": ours["recon_ratio_mean"],
              "against": {row["name"]: {k: float(f"{v:.4g}") for k, v in row["paired"].items()}
                          for row in rows[1:]}}
    s1 = get_scenario("s1")
    ckpt = load_checkpoint(checkpoint)
    card = {"network": "fast", "test_plants": list(s1.test_plants(fold)),
            "training_plants": list(s1.training_plants(fold)), "test_result": result,
            "commit": ckpt.get("provenance", {}).get("commit") or COMMIT_OF_RUNS,
            "scenario": "s1", "fold": fold}
    print(export_network(checkpoint, name, card))


if __name__ == "__main__":
    main(*sys.argv[1:])
