"""Training losses, section 2.1.4."""

from __future__ import annotations

import numpy as np
import torch


def weak_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Weakly supervised loss L^w = sum_i a_i (g_i - g_hat_i)^2 (Eqs. 4-5), batch mean.

    pred, target, mask : (B, M); ``mask`` holds a_i (1 at the executed view v_{t+1}).
    Views with a_i = 0 get exactly zero gradient.
    """
    return (mask * (target - pred) ** 2).sum(dim=1).mean()


def strong_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Strongly supervised loss L^s = sum_i (g_i - g_hat_i)^2 over all M views (Eq. 3),
    batch mean. pred, target : (B, M)."""
    return ((target - pred) ** 2).sum(dim=1).mean()


def weak_target(view: int, ig: float, n_candidates: int) -> tuple[np.ndarray, np.ndarray]:
    """G_t = {0, ..., g_{v_{t+1}}, ..., 0} and its Eq. 5 mask a (one-hot at ``view``).

    Returns two (M,) float32 arrays: target, mask.
    """
    target = np.zeros(n_candidates, dtype=np.float32)
    mask = np.zeros(n_candidates, dtype=np.float32)
    target[view], mask[view] = ig, 1.0
    return target, mask
