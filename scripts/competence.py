"""Minutes to competence: how long the `fast` network trains on S1 fold K before its
planner passes Voxel-NBV on the fold's test plants, and stays there.

    python scripts/competence.py --fold 1 --every 250 --iterations 3000 --out runs/competence/f1

Trains from scratch (``train_sslnbv``, preset ``fast``, label ``--label``), keeping a copy of
the network every ``--every`` iterations; then scores every copy and Voxel-NBV on the same
``--cycles`` test cycles (the harness's paired episodes: plant, pose, start view and sensor
noise fixed by ``--seed``), and prints the training wall time (the run's own clock, scoring
not included) and its CPU time against the AUC beside Voxel-NBV's. With one thread and no
overlap the CPU time is the wall time the run takes alone on a core, so it is the figure to
read on a shared machine (``cpu_time_min``; kept across a resume in ``train/cpu.json``).
Reports the first copy from which every later one is at or above Voxel-NBV's AUC. Writes
``competence.json``, ``competence.csv`` and ``competence.png`` into ``--out``.
``--overlap``: ``SSLConfig.overlap``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fold", type=int, default=1)
    ap.add_argument("--every", type=int, default=250, help="iterations between scored copies")
    ap.add_argument("--iterations", type=int, default=3000)
    ap.add_argument("--cycles", type=int, default=20, help="paired test cycles per score")
    ap.add_argument("--label", default="log_count")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--overlap", action="store_true")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()

    import torch

    from sslnbv.env.factory import CycleFactory
    from sslnbv.evaluation.harness import plan_episodes, run_episodes
    from sslnbv.evaluation.stats import area_under_curve
    from sslnbv.learning.config import ssl_config
    from sslnbv.learning.online import train_sslnbv
    from sslnbv.learning.trainer import snapshot_name
    from sslnbv.world.scenarios import get_scenario

    torch.set_num_threads(args.threads)
    s1 = get_scenario("s1")
    out = Path(args.out)
    run_dir = out / "train"
    marks = tuple(range(args.every, args.iterations + 1, args.every))
    cfg = ssl_config("fast", label=args.label, iterations=args.iterations, eval_every=0,
                     checkpoint_every=args.every, snapshot_at=marks, overlap=args.overlap)
    wall: dict[int, float] = {}
    cpu_file = run_dir / "cpu.json"
    cpu = {int(k): v for k, v in json.loads(cpu_file.read_text()).items()} \
        if cpu_file.exists() else {}
    cpu_start = time.process_time() - max(cpu.values(), default=0.0)

    def progress(row: dict) -> None:
        it = int(row["iteration"])
        wall[it] = float(row["wall_time_s"])
        if it in marks:
            cpu[it] = time.process_time() - cpu_start
            cpu_file.write_text(json.dumps(cpu))
            print(f"trained {it} iterations in {row['wall_time_s'] / 60:.1f} min "
                  f"({cpu[it] / 60:.1f} CPU min)", flush=True)

    resume = (run_dir / "checkpoint.pt").exists()
    train_sslnbv(cfg, CycleFactory(s1, s1.training_plants(args.fold), label=args.label),
                 run_dir, args.seed, resume=resume, progress=progress,
                 device=torch.device("cpu"))
    if resume:  # the clock of the iterations trained before, from the metrics
        with open(run_dir / "metrics.csv", newline="") as fh:
            wall.update({int(r["iteration"]): float(r["wall_time_s"])
                         for r in csv.DictReader(fh)})

    test = CycleFactory(s1, s1.test_plants(args.fold))
    episodes = plan_episodes(s1, {args.fold: s1.test_plants(args.fold)}, args.cycles, args.seed)

    def auc(name: str, **kwargs) -> tuple[float, np.ndarray]:
        records = run_episodes(test, name, episodes, planner_kwargs=kwargs, workers=1)
        per_cycle = np.array([np.mean(r.recon_ratio) for r in records])
        return area_under_curve(np.mean([r.recon_ratio for r in records], axis=0)), per_cycle

    voxel_auc, voxel_cycles = auc("voxel")
    rows = []
    for it in marks:
        a, cycles = auc("sslnbv", checkpoint=str(run_dir / snapshot_name(it)))
        d = cycles - voxel_cycles
        rows.append({"iteration": it, "wall_time_min": wall[it] / 60,
                     "cpu_time_min": cpu[it] / 60, "auc": a,
                     "voxel_auc": voxel_auc, "d_auc": float(d.mean()),
                     "d_auc_ci95": float(1.96 * d.std(ddof=1) / np.sqrt(len(d)))})
        print(f"{it:6d} it  {wall[it] / 60:6.1f} min  {cpu[it] / 60:6.1f} CPU min  AUC {a:.4f}  "
              f"Voxel-NBV {voxel_auc:.4f}  d {d.mean():+.4f} +- {rows[-1]['d_auc_ci95']:.4f}",
              flush=True)
    stays = next((r for i, r in enumerate(rows)
                  if all(q["auc"] >= voxel_auc for q in rows[i:])), None)
    summary = {"fold": args.fold, "label": args.label, "cycles": args.cycles,
               "threads": args.threads, "overlap": args.overlap, "voxel_auc": voxel_auc,
               "passes_and_stays": stays, "rows": rows,
               "load_avg_1min_at_end": round(os.getloadavg()[0], 2)}
    out.mkdir(parents=True, exist_ok=True)
    (out / "competence.json").write_text(json.dumps(summary, indent=1) + "\n")
    with open(out / "competence.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    _plot(rows, voxel_auc, stays, args, out / "competence.png")
    print("passes Voxel-NBV and stays from " + (
        f"iteration {stays['iteration']}, {stays['wall_time_min']:.1f} min "
        f"({stays['cpu_time_min']:.1f} CPU min)" if stays
        else "no scored copy"))


def _plot(rows: list[dict], voxel_auc: float, stays: dict | None, args, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    t = [r["cpu_time_min"] for r in rows]
    ax.errorbar(t, [r["auc"] for r in rows], yerr=[r["d_auc_ci95"] for r in rows], marker="o",
                label="SSL-NBV, fast net (95 % CI of the paired difference)")
    ax.axhline(voxel_auc, color="k", ls="--", label=f"Voxel-NBV ({voxel_auc:.3f})")
    if stays:
        ax.axvline(stays["cpu_time_min"], color="g", ls=":",
                   label=f"passes and stays: {stays['cpu_time_min']:.1f} min")
    ax.set_xlabel("training time alone on one core (CPU time), min")
    ax.set_ylabel(f"AUC, {args.cycles} paired test cycles")
    ax.set_title(f"S1 fold {args.fold}: minutes to competence")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
