"""Table 1 like for like: IG prediction, map integration and the whole decision, apart.

    OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 python scripts/table1.py OUT_DIR \
        [--scenario s1] [--fold 1] [--reps 5] [--seed 0] [--checkpoint s1-fold1] \
        [--device cpu]

Writes ``OUT_DIR/table1.md`` (the table, the machine and its load) and
``OUT_DIR/table1.json`` (every decision's times). The parts and what they hold:
:mod:`sslnbv.studies.table1`. docs/results/s1.md gives the command of its table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import torch

from sslnbv.evaluation.timing import machine
from sslnbv.learning.checkpoint import resolve_checkpoint
from sslnbv.studies.table1 import table1_markdown, time_table1, to_json
from sslnbv.world.scenarios import get_scenario


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--scenario", default="s1")
    ap.add_argument("--fold", type=int, default=1)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--checkpoint", default="s1-fold1",
                    help="trained fast net (a path or a shipped name); 'none' times it "
                         "untrained")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args(argv)
    ckpt = None if args.checkpoint == "none" else resolve_checkpoint(args.checkpoint)
    before = os.getloadavg()
    rows = time_table1(get_scenario(args.scenario), args.fold, args.reps, args.seed, ckpt,
                       device=args.device, progress=lambda s: print(s, file=sys.stderr))
    after = os.getloadavg()
    info = {**machine(), "numba_threads": os.environ.get("NUMBA_NUM_THREADS", "all cores"),
            "torch_threads": torch.get_num_threads(), "load_avg_1min_before": before[0],
            "load_avg_1min_after": after[0], "args": {k: str(v) for k, v in vars(args).items()}}
    args.out.mkdir(parents=True, exist_ok=True)
    lines = [f"Table 1, {args.scenario.upper()} fold {args.fold}, {args.reps} cycles, seed "
             f"{args.seed}, device {args.device}: seconds per decision, mean ± std", "",
             "Wall time:", "", *table1_markdown(rows, args.device), "",
             "CPU time of the process (the work done, whatever else shares the cores):", "",
             *table1_markdown(rows, args.device, cpu=True), "",
             f"Machine: {info['cpu']}, {info['cores']} cores, torch {info['torch']} with "
             f"{info['torch_threads']} thread(s), numba threads {info['numba_threads']}; "
             f"1-min load average {before[0]:.2f} before, {after[0]:.2f} after."]
    (args.out / "table1.md").write_text("\n".join(lines) + "\n")
    (args.out / "table1.json").write_text(json.dumps({"machine": info, "rows": to_json(rows)},
                                                     indent=1))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
