"""The prepared GPU check (at most about five minutes on a CUDA machine).

    python scripts/gpu_check.py [--out docs/results/bench-gpu.json] [--iterations 1000]

1. CUDA forward and backward of the `fast` and paper networks equal the CPU's within
   tolerance (same weights, same batch, training mode: loss, every gradient; eval mode:
   the predictions), in fp32.
2. The B = 32 training step and the decision (one state, 33 views) of both presets on
   the GPU, medians after warm-up, beside the GPU's own fp32 GEMM rate and the steps'
   floor ratios.
3. ``--iterations`` whole `fast` iterations of the online loop on S1 (fold 1 plants) on
   the GPU: wall time.

Writes the figures to ``--out``. Without CUDA it says so and exits 0, writing nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("docs/results/bench-gpu.json"))
    ap.add_argument("--iterations", type=int, default=1000)
    args = ap.parse_args()

    import torch

    if not torch.cuda.is_available():
        print("no CUDA device here: nothing checked, nothing written", file=sys.stderr)
        return 0

    from sslnbv.bench.measure import (
        _filled_buffer,
        bench_online_loop,
        bench_scene,
        bench_train_step,
        gemm_trial,
    )
    from sslnbv.evaluation.timing import machine, median_time
    from sslnbv.learning.config import ssl_config
    from sslnbv.learning.losses import weak_loss
    from sslnbv.learning.network import build_network, predict_ig, sample_points
    from sslnbv.world.scenarios import get_scenario

    start = time.perf_counter()
    cuda, cpu = torch.device("cuda"), torch.device("cpu")
    s1 = get_scenario("s1")
    cycle = bench_scene(s1)
    acc, visited = cycle.state.accumulated, cycle.state.visited
    out: dict = {"machine": machine(), "gpu": torch.cuda.get_device_name(0),
                 "gemm_gflops_fp32": float(np.median([gemm_trial(cuda, 4096)()
                                                      for _ in range(5)]))}
    for preset in ("fast", "paper"):
        cfg = ssl_config(preset, network={"precision": "fp32"})
        net_cpu = build_network(cfg.network, 33, cpu, torch.Generator().manual_seed(0))
        net_gpu = build_network(cfg.network, 33, cpu, torch.Generator().manual_seed(0)).to(cuda)
        buffer = _filled_buffer(cfg, 33, acc, 64, np.random.default_rng(0))
        batch = buffer.sample(32, np.random.default_rng(1))
        grads, losses = {}, {}
        for dev, net in ((cpu, net_cpu), (cuda, net_gpu)):
            net.train()
            torch.backends.cuda.matmul.allow_tf32 = False  # fp32 against fp32
            torch.backends.cudnn.allow_tf32 = False
            b = [t.to(dev) for t in batch]
            loss = weak_loss(net(b[0], b[1]), b[2], b[3])
            net.zero_grad(set_to_none=True)
            loss.backward()
            losses[dev.type] = float(loss.detach())
            grads[dev.type] = {k: p.grad.detach().cpu() for k, p in net.named_parameters()
                               if p.grad is not None}
        grad_err = max(float((grads["cuda"][k] - g).abs().max() / (g.abs().max() + 1e-12))
                       for k, g in grads["cpu"].items())
        pts = sample_points(acc, cfg.network.n_points, np.random.default_rng(2))
        pred_err = float(np.abs(predict_ig(net_gpu, pts, visited, cuda)
                                - predict_ig(net_cpu, pts, visited, cpu)).max())
        loss_err = abs(losses["cuda"] - losses["cpu"]) / abs(losses["cpu"])
        fresh = build_network(cfg.network, 33, cuda, torch.Generator().manual_seed(0))
        step = bench_train_step(fresh, cfg, buffer, 32, cuda, 7, gemm_n=4096)
        decision = median_time(lambda n=fresh, p=pts: predict_ig(n, p, visited, cuda), 21)
        out[preset] = {
            "loss_rel_err": loss_err, "grad_max_rel_err": grad_err, "pred_max_abs_err": pred_err,
            "equal_within_tolerance": loss_err < 1e-4 and grad_err < 1e-3 and pred_err < 1e-4,
            "train_step_s": step["seconds"], "train_floor_ratio": step["floor_ratio"],
            "decision_s": decision}
        print(preset, json.dumps(out[preset]), flush=True)
    loop = bench_online_loop(s1, quick=False, overlap=False, iterations=args.iterations,
                             device="cuda")
    out["fast_iterations"] = {"iterations": args.iterations, "wall_s": loop["wall_s"],
                              "median_training_iteration_s": loop["iteration_s"]}
    out["check_s"] = time.perf_counter() - start
    out["load_avg_1min"] = round(os.getloadavg()[0], 2)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out} in {out['check_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
