"""Weight averaging of a run's snapshots (SWA: Izmailov et al. 2018, "Averaging Weights
Leads to Wider Optima and Better Generalization").

SSL-NBV trains at a constant learning rate on one weak label per sample (Eq. 4), and its
snapshots do not settle: on S1 fold 1 the networks at 5,000, 6,000, 7,500 and 10,000
iterations scored AUC 0.765-0.779 on the test plants (``docs/results/labels.md``). Their
equal-weight average is one network near the centre of the region the run wanders in.

Averaged BatchNorm weights do not match averaged running statistics, so the statistics
are measured again: the averaged network runs in training mode over the replay buffer of
the last snapshot (the samples it was last trained on), as SWA's ``update_bn`` does.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from sslnbv.learning.buffer import ReplayBuffer
from sslnbv.learning.checkpoint import load_checkpoint, network_from_checkpoint, save_checkpoint
from sslnbv.learning.network import PCNBVNet, flushed_denormals

SAME_IN_EVERY_SNAPSHOT = ("method", "n_candidates", "network_config")
"""What the averaged checkpoints must share: one network shape, one planner."""


def average_state(states: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """The element-wise mean of every floating-point parameter of ``states``.

    BatchNorm running statistics and counters are taken from the last state, to be
    replaced by :func:`recompute_batchnorm`.
    """
    last = states[-1]
    return {k: torch.stack([s[k] for s in states]).mean(dim=0)
            if v.is_floating_point() and not k.endswith(("running_mean", "running_var"))
            else v.clone() for k, v in last.items()}


@torch.no_grad()
def recompute_batchnorm(net: PCNBVNet, buffer: ReplayBuffer, batch_size: int) -> int:
    """Measure every BatchNorm layer's running mean and variance again: the mean over
    the buffer's full batches (in buffer order) of each batch's statistics. Returns the
    samples used. The network is left in eval mode."""
    layers = [m for m in net.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    n = len(buffer) // batch_size * batch_size
    if layers and n == 0:
        raise ValueError(f"the replay buffer holds {len(buffer)} samples, fewer than one "
                         f"batch of {batch_size}: BatchNorm cannot be measured")
    momenta = [m.momentum for m in layers]
    for m in layers:
        m.reset_running_stats()
        m.momentum = None  # a cumulative average: every batch counts the same
    device = next(net.parameters()).device
    net.train()
    with flushed_denormals():
        for start in range(0, n, batch_size):
            batch = buffer.get(np.arange(start, start + batch_size), device)
            net(batch.points, batch.view_state)
    for m, momentum in zip(layers, momenta, strict=True):
        m.momentum = momentum
    net.eval()
    return n


def run_identity(ckpt: dict) -> dict[str, Any]:
    """What tells a checkpoint's run from another's: its ``provenance.run`` where it has
    one (kept through resumes), else what it was trained on and its seed."""
    prov = ckpt.get("provenance") or {}
    if prov.get("run"):
        return {"run": prov["run"]}
    found = {"scenario": prov.get("scenario"), "fold": prov.get("fold"),
             "plants": sorted(prov.get("plants") or []) or None,
             "label": ckpt["train_config"].get("label"),
             "seed": (ckpt.get("extra") or {}).get("rng_seed")}
    return {k: v for k, v in found.items() if v is not None}


def check_one_run(paths: list[str | Path], ckpts: list[dict]) -> None:
    """Refuse snapshots of different runs: their average is no run's network, and its
    provenance (the last one's) would not say what the others were trained on."""
    first = run_identity(ckpts[0])
    for path, ckpt in zip(paths[1:], ckpts[1:], strict=True):
        other = run_identity(ckpt)
        keys = sorted(k for k in set(first) & set(other) if first[k] != other[k])
        if keys:
            what = "; ".join(f"{k} {first[k]} vs {other[k]}" for k in keys)
            raise ValueError(f"{paths[0]} and {path} are snapshots of different runs ({what})"
                             f": average snapshots of one run")


def average_checkpoints(paths: list[str | Path], out: str | Path,
                        device: torch.device | None = None) -> dict[str, Any]:
    """Write to ``out`` the checkpoint of the averaged network of ``paths`` (a run's
    snapshots, oldest first) and return what was done.

    The new checkpoint is the last snapshot with its network replaced (so it plans, and
    its cards and provenance read, like that snapshot) and ``provenance.averaged_from``
    naming the snapshots and their iterations.

    Raises
    ------
    ValueError
        Fewer than two checkpoints, checkpoints of different runs (:func:`run_identity`),
        methods, view sets or network shapes, a last one without its replay buffer, or
        ``out`` a folder.
    """
    if Path(out).is_dir():
        raise ValueError(f"out {out} is a folder; give a checkpoint file")
    if len(paths) < 2:
        raise ValueError(f"averaging needs at least two checkpoints, got {len(paths)}")
    device = device or torch.device("cpu")
    ckpts = [load_checkpoint(p, map_location=device) for p in paths]
    for key in SAME_IN_EVERY_SNAPSHOT:
        values = {str(c[key]) for c in ckpts}
        if len(values) > 1:
            raise ValueError(f"the checkpoints differ in {key} ({' vs '.join(sorted(values))})"
                             f": average snapshots of one run")
    check_one_run(paths, ckpts)
    last = ckpts[-1]
    if not last["buffer"]:
        raise ValueError(f"{paths[-1]} keeps no replay buffer (a shipped network?): "
                         f"average a run's own snapshots, whose buffer measures BatchNorm")
    net = network_from_checkpoint(last, device)
    net.load_state_dict(average_state([c["model"] for c in ckpts]))
    buffer = ReplayBuffer(last["buffer"]["capacity"], last["buffer"]["n_points"],
                          last["buffer"]["n_candidates"], net.cfg.in_channels)
    buffer.load_state_dict(last["buffer"])
    samples = recompute_batchnorm(net, buffer, int(last["train_config"]["batch_size"]))
    sources = [{"path": str(p), "iteration": int(c["iteration"])}
               for p, c in zip(paths, ckpts, strict=True)]
    provenance = {**last.get("provenance", {}), "averaged_from": sources}
    save_checkpoint(out, {**last, "model": net.state_dict(), "provenance": provenance})
    return {"checkpoint": str(out), "averaged_from": sources, "batchnorm_samples": samples}


def averaged_line(result: dict[str, Any]) -> str:
    """An :func:`average_checkpoints` result in one line."""
    return (f"averaged the networks at iterations "
            f"{', '.join(str(s['iteration']) for s in result['averaged_from'])}; BatchNorm "
            f"measured on {result['batchnorm_samples']} samples -> {result['checkpoint']}")
