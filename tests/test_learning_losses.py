"""Eqs. 3-5: strong and weak losses."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sslnbv.learning.losses import strong_loss, weak_loss, weak_target


def test_weak_loss_hand_values():
    pred = torch.tensor([[0.5, 0.2, 0.9], [0.0, 0.0, 0.0]])
    target = torch.tensor([[0.0, 0.6, 0.0], [0.0, 0.0, 0.4]])
    mask = torch.tensor([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    # sample 1: (0.6 - 0.2)^2 = 0.16; sample 2: 0.4^2 = 0.16; batch mean 0.16
    assert weak_loss(pred, target, mask).item() == pytest.approx(0.16, abs=1e-6)


def test_strong_loss_hand_values():
    pred = torch.tensor([[0.5, 0.2], [0.0, 1.0]])
    target = torch.tensor([[0.0, 0.6], [0.0, 0.0]])
    # (0.25 + 0.16 = 0.41) and (1.0): mean 0.705
    assert abs(strong_loss(pred, target).item() - 0.705) < 1e-6
    assert abs(weak_loss(pred, target, torch.ones_like(pred)).item() - 0.705) < 1e-6


def test_mask_exactly_ignores_the_other_views():
    pred = torch.tensor([[0.3, -2.0, 5.0, 0.1]], requires_grad=True)
    target, mask = (torch.from_numpy(a)[None] for a in weak_target(2, 0.7, 4))
    weak_loss(pred, target, mask).backward()
    grad = pred.grad[0]
    assert grad[2].item() == pytest.approx(2 * (5.0 - 0.7), abs=1e-5)
    assert torch.equal(grad[[0, 1, 3]], torch.zeros(3))  # exactly zero, not small
    # changing an unmasked prediction does not change the loss
    other = pred.detach().clone()
    other[0, 1] = 100.0
    assert weak_loss(other, target, mask) == weak_loss(pred.detach(), target, mask)


def test_weak_target():
    target, mask = weak_target(1, 0.25, 3)
    assert target.tolist() == [0.0, 0.25, 0.0] and mask.tolist() == [0.0, 1.0, 0.0]
    assert target.dtype == np.float32 and mask.dtype == np.float32
