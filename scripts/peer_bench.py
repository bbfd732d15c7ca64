"""Our paper network against the public PyTorch port of PC-NBV, side by side.

    python scripts/peer_bench.py PATH_TO_PORT [--threads 2] [--rounds 5]

``PATH_TO_PORT``: a checkout of the port (the directory holding ``models/pc_nbv.py``,
e.g. github.com/zhanhz/PC-NBV_pytorch); nothing of it is part of this repository. In one
process at ``--threads`` torch threads, on the same 512-point input (a sample of the
bench's S1 cloud, plant T6, three views taken) and M = 33: the decision (one forward pass
in eval mode, no graph) and a B = 32 training step (forward, weak loss, backward, Adam lr
1e-3, weight decay 1e-6). Trials alternate between the two networks so both see the same
load; medians, and the port's time over ours. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
import torch


def _median_alternating(fns: dict, rounds: int, warmup: int = 1) -> dict[str, float]:
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(rounds):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    return {k: float(np.median(v)) for k, v in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("port", help="checkout of the PyTorch PC-NBV port (holds models/pc_nbv.py)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=5, help="training trials per network")
    ap.add_argument("--decision-rounds", type=int, default=21)
    args = ap.parse_args()

    from sslnbv.bench.measure import bench_scene
    from sslnbv.learning.config import ssl_config
    from sslnbv.learning.losses import weak_loss
    from sslnbv.learning.network import build_network, predict_ig, sample_points
    from sslnbv.learning.trainer import make_optimizer, optimisation_step
    from sslnbv.world.scenarios import get_scenario

    sys.path.insert(0, os.path.abspath(args.port))
    from models.pc_nbv import AutoEncoder  # the port's network

    torch.set_num_threads(args.threads)
    m, b = 33, 32
    cycle = bench_scene(get_scenario("s1"))
    rng = np.random.default_rng(0)
    acc = cycle.state.accumulated
    cfg = ssl_config("paper", network={"precision": "fp32"})
    ours = build_network(cfg.network, m, torch.device("cpu"), torch.Generator().manual_seed(0))
    torch.manual_seed(0)
    port = AutoEncoder(views=m)

    one = sample_points(acc, 512, rng).astype(np.float32)
    visited = cycle.state.visited
    one_t = torch.from_numpy(one).T.unsqueeze(0).contiguous()  # the port's (B, 3, N)
    vs_t = torch.as_tensor(visited, dtype=torch.float32).unsqueeze(0)

    def port_decision() -> None:
        port.eval()
        with torch.inference_mode():
            port(one_t, vs_t)

    decision = _median_alternating({"ours": lambda: predict_ig(ours, one, visited, "cpu"),
                                    "port": port_decision}, args.decision_rounds)

    points = torch.from_numpy(np.stack([sample_points(acc, 512, rng) for _ in range(b)])
                              .astype(np.float32))
    view_state = torch.as_tensor(rng.random((b, m)) < 0.2, dtype=torch.float32)
    target = torch.zeros(b, m)
    mask = torch.zeros(b, m)
    cols = torch.as_tensor(rng.integers(m, size=b))
    target[torch.arange(b), cols] = torch.as_tensor(rng.random(b), dtype=torch.float32)
    mask[torch.arange(b), cols] = 1

    from sslnbv.learning.buffer import ReplayBatch

    batch = ReplayBatch(points, view_state, target, mask)
    opt_ours, _ = make_optimizer(ours, cfg.lr, cfg.weight_decay, 0, cfg.lr_gamma)
    opt_port = torch.optim.Adam(port.parameters(), lr=1e-3, weight_decay=1e-6)
    port_points = points.transpose(1, 2).contiguous()

    def port_step() -> None:
        port.train()
        _, pred = port(port_points, view_state)
        loss = weak_loss(pred, target, mask)
        opt_port.zero_grad(set_to_none=True)
        loss.backward()
        opt_port.step()

    train = _median_alternating(
        {"ours": lambda: optimisation_step(ours, opt_ours, None, batch, weak=True),
         "port": port_step}, args.rounds)
    print(json.dumps({
        "threads": args.threads, "load_avg_1min": round(os.getloadavg()[0], 2),
        "decision_s": decision, "train_step_s": train,
        "decision_port_over_ours": decision["port"] / decision["ours"],
        "train_port_over_ours": train["port"] / train["ours"],
        "targets": {"decision_port_over_ours": ">= 1.7", "train_port_over_ours": ">= 3"}}))


if __name__ == "__main__":
    main()
