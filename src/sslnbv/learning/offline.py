"""Offline strongly supervised PC-NBV training, the baseline of section 2.2.4.

Two phases: collect F samples, each labelled for *all* M candidates against the current
accumulated cloud (A_off = F x M annotations, section 2.3.2) with the ground-truth
coverage gain PC-NBV was designed for (or a self-supervised label, ``OfflineConfig.label``),
on cycles driven by random views; then train the same network for whole epochs with the
strong loss L^s (Eq. 3). Checkpoints use the SSL-NBV format (method ``"pcnbv"``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sslnbv.env import ReconstructionCycle
from sslnbv.learning.buffer import ReplayBuffer
from sslnbv.learning.checkpoint import (
    CHECKPOINT_NAME,
    FORMAT_VERSION,
    config_dict,
    init_network,
    rng_states,
    save_checkpoint,
)
from sslnbv.learning.config import OfflineConfig
from sslnbv.learning.network import (
    build_network,
    network_points,
    pick_device,
)
from sslnbv.learning.trainer import (
    EnvFactory,
    MetricsLog,
    Progress,
    TrainingRun,
    check_label,
    evaluate_cycles,
    make_optimizer,
    make_rngs,
    optimisation_step,
    restore_training,
)

METRIC_COLUMNS = ("iteration", "epoch", "loss", "annotations", "samples", "eval_recon",
                  "wall_time_s")


def train_pcnbv(
    cfg: OfflineConfig,
    env_factory: EnvFactory,
    out_dir: str | Path,
    rng_seed: int,
    init_checkpoint: str | Path | None = None,
    resume: bool = False,
    progress: Progress | None = None,
    device: torch.device | None = None,
    provenance: dict[str, Any] | None = None,
) -> Path:
    """Collect F strongly labelled samples, then train PC-NBV offline with L^s (Eq. 3).

    Arguments as for :func:`~sslnbv.learning.online.train_sslnbv`. ``resume`` continues
    collection from the last checkpointed cycle, or training from the last epoch.
    Returns the final checkpoint.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    device = device or pick_device()
    run = _resume(cfg, out_dir, device) if resume else _start(
        cfg, env_factory, rng_seed, init_checkpoint, device)
    if provenance is not None:  # what the network was trained on: scenario, plants, label
        run.provenance = provenance
    metrics = MetricsLog(out_dir / "metrics.csv", METRIC_COLUMNS,
                         keep_until=run.iteration if resume else None)
    clock = time.perf_counter() - run.wall_time_s
    path = out_dir / CHECKPOINT_NAME

    # Phase 1: F samples, each with the true IG of all M views (A_off = F x M).
    while run.samples < cfg.n_samples:
        collect_cycle(run, cfg, env_factory)
        if run.samples >= run.next_checkpoint or run.samples >= cfg.n_samples:
            run.next_checkpoint = run.samples + cfg.checkpoint_every
            run.wall_time_s = time.perf_counter() - clock
            save_checkpoint(path, _payload(run, cfg))
    # Phase 2: whole epochs over the F samples with the strong loss L^s (Eq. 3).
    while run.epoch < cfg.epochs:
        loss = train_epoch(run, cfg, device)
        run.epoch += 1
        run.wall_time_s = time.perf_counter() - clock
        row = {"iteration": run.iteration, "epoch": run.epoch, "loss": loss,
               "annotations": run.annotations, "samples": run.samples, "eval_recon": None,
               "wall_time_s": run.wall_time_s}
        if cfg.eval_every and run.epoch % cfg.eval_every == 0:
            n_views = min(cfg.views_per_cycle, run.net.n_candidates)
            row["eval_recon"] = evaluate_cycles(run.net, env_factory, cfg.eval_cycles,
                                                n_views, run.val_seed, device)
        metrics.write(row)
        if progress is not None:
            progress(row)
        save_checkpoint(path, _payload(run, cfg))
    metrics.close()
    if not path.exists():
        save_checkpoint(path, _payload(run, cfg))
    return path


def collect_cycle(run: _Run, cfg: OfflineConfig, env_factory: EnvFactory) -> None:
    """One cycle of random views; before every move, one sample labelled for all views."""
    rng = run.rngs["env"]
    cycle = env_factory(np.random.default_rng(int(rng.integers(2**63))))
    if cfg.label != "coverage":
        check_label(cycle, cfg.label)  # once a cycle, not once a view
    m = run.net.n_candidates
    state = cycle.reset(int(rng.integers(m)))
    ones = np.ones(m, dtype=np.float32)
    while run.samples < cfg.n_samples:
        points = network_points(state, run.net.cfg, run.rngs["act"])
        labels = np.array([strong_label(cycle, v, cfg.label) for v in range(m)],
                          dtype=np.float32)
        run.buffer.add(points, state.view_state, labels, ones)
        run.samples += 1
        run.annotations += m  # every candidate visited once to label this sample
        if state.step >= min(cfg.views_per_cycle, m) - 1:
            break
        state = cycle.step(int(rng.choice(np.flatnonzero(~state.visited))))


def strong_label(cycle: ReconstructionCycle, view: int, label: str) -> float:
    """The offline label of ``view``: ground-truth ``coverage`` gain, or the cycle's own."""
    return cycle.coverage_gain(view) if label == "coverage" else cycle.candidate_label(view)


def train_epoch(run: _Run, cfg: OfflineConfig, device: torch.device) -> float:
    """One pass over the data in random order (a last partial batch is dropped, so
    BatchNorm never sees a batch of one); returns the mean loss."""
    n = len(run.buffer)
    size = min(cfg.batch_size, n)
    order = run.rngs["replay"].permutation(n)
    losses = []
    for i in range(n // size):
        batch = run.buffer.get(order[i * size:(i + 1) * size], device)
        losses.append(optimisation_step(run.net, run.optimizer, None, batch, weak=False))
        run.iteration += 1
    if run.scheduler is not None:
        run.scheduler.step()  # StepLR counts epochs here (PyTorch port of PC-NBV)
    return float(np.mean(losses))


@dataclass
class _Run(TrainingRun):
    """An offline run: collection progress, then epochs."""

    samples: int = 0
    next_checkpoint: int = 0
    epoch: int = 0
    iteration: int = 0
    annotations: int = 0
    wall_time_s: float = 0.0
    provenance: dict[str, Any] = field(default_factory=dict)


def _start(cfg: OfflineConfig, env_factory: EnvFactory, rng_seed: int,
           init_checkpoint: str | Path | None, device: torch.device) -> _Run:
    rngs, torch_gen, val_seed = make_rngs(rng_seed)
    # M from a throw-away cycle on its own generator (the run's generators are untouched)
    m = env_factory(np.random.default_rng(val_seed + 1)).n_candidates
    if init_checkpoint is not None:
        net = init_network(init_checkpoint, cfg.network, device)
        if net.n_candidates != m:
            raise ValueError(f"{init_checkpoint} predicts {net.n_candidates} views, the "
                             f"environment has {m}; fine-tune only on the same view count")
    else:
        net = build_network(cfg.network, m, device, torch_gen)
    optimizer, scheduler = make_optimizer(net, cfg.lr, cfg.weight_decay, cfg.lr_step_epochs,
                                          cfg.lr_gamma)
    buffer = ReplayBuffer(cfg.n_samples, net.cfg.n_points, m, net.cfg.in_channels)
    return _Run(net, optimizer, scheduler, buffer, rngs, torch_gen, rng_seed, val_seed,
                next_checkpoint=cfg.checkpoint_every)


def _resume(cfg: OfflineConfig, out_dir: Path, device: torch.device) -> _Run:
    ckpt, net, optimizer, scheduler, buffer, rngs, torch_gen = restore_training(
        out_dir, "pcnbv", cfg, cfg.lr_step_epochs, cfg.n_samples, device)
    extra = ckpt["extra"]
    return _Run(net, optimizer, scheduler, buffer, rngs, torch_gen, extra["rng_seed"],
                extra["val_seed"], extra["samples"], extra["next_checkpoint"], extra["epoch"],
                ckpt["iteration"], ckpt["annotations"], ckpt["wall_time_s"],
                provenance=ckpt.get("provenance", {}))


def _payload(run: _Run, cfg: OfflineConfig) -> dict[str, Any]:
    return {
        "format": FORMAT_VERSION, "method": "pcnbv", "n_candidates": run.net.n_candidates,
        "network_config": config_dict(run.net.cfg), "train_config": config_dict(cfg),
        "model": run.net.state_dict(), "optimizer": run.optimizer.state_dict(),
        "scheduler": None if run.scheduler is None else run.scheduler.state_dict(),
        "buffer": run.buffer.state_dict(), "rng": rng_states(run.rngs, run.torch_gen),
        "iteration": run.iteration, "epsilon": 0.0, "annotations": run.annotations,
        "wall_time_s": run.wall_time_s, "provenance": run.provenance,
        "extra": {"rng_seed": run.rng_seed, "val_seed": run.val_seed, "samples": run.samples,
                  "next_checkpoint": run.next_checkpoint, "epoch": run.epoch},
    }
