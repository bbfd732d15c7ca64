"""What every trainer shares (:mod:`~sslnbv.learning.online`, :mod:`~sslnbv.learning.offline`,
:mod:`~sslnbv.learning.actors`): the Adam step with L^w / L^s (Eqs. 3-5), the run's
generators, validation cycles, the metrics file, and resuming a run from its checkpoint."""

from __future__ import annotations

import csv
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sslnbv.env import ReconstructionCycle
from sslnbv.files import named_os_error
from sslnbv.learning.buffer import ReplayBatch, ReplayBuffer
from sslnbv.learning.checkpoint import (
    CHECKPOINT_NAME,
    config_dict,
    load_checkpoint,
    network_from_checkpoint,
    restore_rng_states,
)
from sslnbv.learning.exploration import argmax_unvisited
from sslnbv.learning.losses import weak_loss
from sslnbv.learning.network import PCNBVNet, flushed_denormals, network_points, predict_ig

log = logging.getLogger(__name__)

EnvFactory = Callable[[np.random.Generator], ReconstructionCycle]
"""Makes the cycle of a random training plant and pose from a generator."""


Progress = Callable[[dict[str, Any]], None]
"""Called with each metrics row."""


RNG_NAMES = ("env", "act", "replay")
"""The numpy generators of a run: cycles and start views; sampling and exploration;
replay batches."""


def snapshot_name(iteration: int) -> str:
    """File name of the copy of the checkpoint kept at ``iteration`` (``cfg.snapshot_at``)."""
    return f"checkpoint-{iteration}.pt"


def optimisation_step(net: PCNBVNet, optimizer: torch.optim.Optimizer,
                      scheduler: torch.optim.lr_scheduler.LRScheduler | None,
                      batch: ReplayBatch, weak: bool) -> float:
    """One Adam update on ``batch`` with L^w (Eqs. 4-5) or L^s (Eq. 3); returns the loss."""
    net.train()
    with flushed_denormals():
        pred = net(batch.points, batch.view_state)
        # L^s is L^w with every a_i = 1; strong batches carry an all-ones mask.
        loss = weak_loss(pred, batch.target, batch.mask if weak else torch.ones_like(pred))
        if not torch.isfinite(loss):  # an update now would spread NaN into every weight
            raise FloatingPointError(
                f"training diverged: the loss is {float(loss.detach())}; the last checkpoint holds "
                "the network before it: resume from it with a lower learning rate "
                "(the setting lr=...)")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    if scheduler is not None:
        scheduler.step()
    return float(loss.detach())


def adam_implementation(net: torch.nn.Module) -> dict[str, bool]:
    """Adam's ``fused`` / ``foreach`` flags for ``net``: the fused kernel (one pass over
    every parameter, torch's own) where all parameters are float on the CPU or CUDA, else
    the per-parameter loop. The same update either way (within rounding: the fused
    kernel computes it in another order); on the CPU the loop's many small ops cost a
    `fast` step 5-60 % (more on a loaded machine), the fused kernel about 1 %."""
    params = list(net.parameters())
    fused = bool(params) and all(p.device.type in ("cpu", "cuda") and p.dtype.is_floating_point
                                 for p in params)
    return {"fused": fused, "foreach": False}


def make_optimizer(net: PCNBVNet, lr: float, weight_decay: float, step: int, gamma: float,
                   fused: bool | None = None
                   ) -> tuple[torch.optim.Adam, torch.optim.lr_scheduler.StepLR | None]:
    """Adam and, when ``step`` > 0, StepLR(step, gamma) stepped once per update.

    ``fused``: Adam's fused kernel (default :func:`adam_implementation`'s choice);
    ``False`` is the per-parameter reference loop the tests hold it to.
    """
    use_fused = adam_implementation(net)["fused"] if fused is None else fused
    optimizer = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay,
                                 fused=use_fused, foreach=False)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step, gamma) if step > 0 else None
    return optimizer, scheduler


@torch.inference_mode()
def evaluate_cycles(net: PCNBVNet, env_factory: EnvFactory, n_cycles: int, n_views: int,
                    seed: int, device: torch.device) -> float:
    """Mean final reconstruction ratio R of greedy planning on fixed validation cycles.

    The cycles (plants, poses, start views, point samples) depend on ``seed`` only, so
    every evaluation of a run scores the same set. NaN where the source has no ground
    truth.
    """
    scores = []
    for cycle_seed in np.random.SeedSequence(seed).generate_state(n_cycles, np.uint64):
        rng = np.random.default_rng(int(cycle_seed))
        cycle = env_factory(rng)
        state = cycle.reset(int(rng.integers(cycle.n_candidates)))
        while state.step < n_views:
            points = network_points(state, net.cfg, rng)
            state = cycle.step(argmax_unvisited(
                predict_ig(net, points, state.view_state, device), state.visited))
        scores.append(state.recon_ratio[-1] if state.recon_ratio else np.nan)
    return float(np.mean(scores))


class MetricsLog:
    """A CSV file written row by row; on resume keeps only rows up to the checkpoint."""

    def __init__(self, path: Path, columns: tuple[str, ...], keep_until: int | None) -> None:
        kept: list[dict[str, str]] = []
        if keep_until is not None and path.exists():
            with open(path, newline="") as fh:
                kept = [r for r in csv.DictReader(fh) if int(r["iteration"]) <= keep_until]
        self._fh = open(path, "w", newline="")
        self._writer = csv.DictWriter(self._fh, fieldnames=columns)
        self._writer.writeheader()
        self._writer.writerows(kept)

    def write(self, row: dict[str, Any]) -> None:
        with named_os_error(self._fh.name):
            self._writer.writerow({k: "" if v is None else v for k, v in row.items()})
            self._fh.flush()

    def close(self) -> None:
        self._fh.close()


@dataclass
class TrainingRun:
    """What every trainer's run holds: network, optimiser, data and generators."""

    net: PCNBVNet
    optimizer: torch.optim.Adam
    scheduler: torch.optim.lr_scheduler.StepLR | None
    buffer: ReplayBuffer
    rngs: dict[str, np.random.Generator]
    torch_gen: torch.Generator
    rng_seed: int
    val_seed: int


def check_label(cycle: ReconstructionCycle, label: str) -> None:
    """The environment must measure the label the config trains on."""
    if cycle.label != label:
        raise ValueError(f"the environment's cycles measure the {cycle.label!r} label, the "
                         f"config trains on {label!r}: build them with label={label!r}")


def make_rngs(seed: int) -> tuple[dict[str, np.random.Generator], torch.Generator, int]:
    """Independent numpy generators (:data:`RNG_NAMES`), a torch generator and a
    validation seed, all derived from ``seed``."""
    children = np.random.SeedSequence(seed).spawn(len(RNG_NAMES) + 2)
    rngs = {name: np.random.default_rng(ss) for name, ss in zip(RNG_NAMES, children,
                                                                  strict=False)}
    torch_gen = torch.Generator().manual_seed(int(children[-2].generate_state(1)[0]))
    return rngs, torch_gen, int(children[-1].generate_state(1)[0])


def restore_training(out_dir: Path, method: str, cfg: Any, lr_step: int, capacity: int,
                     device: torch.device) -> tuple:
    """What every trainer resumes from its checkpoint: the checkpoint itself, the network,
    the optimiser and scheduler, the replay buffer and the generators."""
    ckpt = load_checkpoint(out_dir / CHECKPOINT_NAME)
    if ckpt["method"] != method:
        raise ValueError(f"{out_dir / CHECKPOINT_NAME} is a {ckpt['method']!r} checkpoint; "
                         f"resume it with its own trainer")
    warn_config_change(ckpt["train_config"], config_dict(cfg))
    net = network_from_checkpoint(ckpt, device)
    optimizer, scheduler = make_optimizer(net, cfg.lr, cfg.weight_decay, lr_step, cfg.lr_gamma)
    optimizer.load_state_dict(ckpt["optimizer"])
    for group in optimizer.param_groups:  # a checkpoint's flags are not its state
        group.update(adam_implementation(net))
    if scheduler is not None and ckpt["scheduler"] is not None:
        scheduler.load_state_dict(ckpt["scheduler"])
    buffer = ReplayBuffer(capacity, net.cfg.n_points, net.n_candidates, net.cfg.in_channels)
    buffer.load_state_dict(ckpt["buffer"])
    rngs, torch_gen, _ = make_rngs(ckpt["extra"]["rng_seed"])
    restore_rng_states(ckpt["rng"], rngs, torch_gen)
    return ckpt, net, optimizer, scheduler, buffer, rngs, torch_gen


RESUME_MAY_CHANGE = ("iterations", "epochs", "eval_every", "eval_cycles", "checkpoint_every",
                     "snapshot_at")
"""Config fields that may differ between a run and its resumption without a warning."""


def warn_config_change(saved: dict[str, Any], now: dict[str, Any]) -> None:
    """Log the fields (other than :data:`RESUME_MAY_CHANGE`) a resume changes. A field
    the checkpoint lacks was added to the config after it was written: not a change."""
    changed = sorted(k for k in set(saved) | set(now)
                     if k not in RESUME_MAY_CHANGE and k in saved and saved[k] != now.get(k))
    if changed:
        log.warning("resuming with a changed config (%s): the network and the optimiser "
                    "keep the checkpoint's settings, other changes apply from here on",
                    ", ".join(changed))


