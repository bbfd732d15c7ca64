"""A fine-tuned network with its start network's BatchNorm statistics: is forgetting in them?

    python scripts/swap_batchnorm.py FINE_TUNED.pt START OUT.pt

FINE_TUNED.pt keeps its weights (convolutions, linear layers, BatchNorm's scale and shift);
its BatchNorm running means and variances become START's (a checkpoint or a shipped
network's name). Scored on the old crop, the result tells how much of the forgetting the
statistics alone explain (docs/results/adaptation.md, "Forgetting").
"""

from __future__ import annotations

import sys

from sslnbv.learning.checkpoint import load_checkpoint, resolve_checkpoint, save_checkpoint


def main(fine_tuned: str, start: str, out: str) -> None:
    ckpt = load_checkpoint(fine_tuned)
    stats = {k: v for k, v in load_checkpoint(resolve_checkpoint(start))["model"].items()
             if k.rsplit(".", 1)[-1] in ("running_mean", "running_var", "num_batches_tracked")}
    if not stats:
        raise SystemExit(f"{start} has no BatchNorm statistics")
    ckpt["model"].update({k: v.clone() for k, v in stats.items()})
    save_checkpoint(out, ckpt)
    print(f"{len(stats)} BatchNorm tensors of {start} -> {out}")


if __name__ == "__main__":
    main(*sys.argv[1:])
