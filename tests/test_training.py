"""SSL-NBV on the real simulated environment: the weakly supervised loss falls."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from sslnbv.env.factory import CycleFactory
from sslnbv.learning.config import ssl_config
from sslnbv.learning.online import train_sslnbv

pytestmark = pytest.mark.slow  # starts Ray / ROS, trains or runs a study: make check skips it

def test_tiny_online_run_loss_falls(tmp_path, small_s1):
    factory = CycleFactory(small_s1, ("toy",))
    cfg = ssl_config("tiny", iterations=120)
    train_sslnbv(cfg, factory, tmp_path, rng_seed=0, device=torch.device("cpu"))
    with open(tmp_path / "metrics.csv") as f:
        losses = [float(r["loss"]) for r in csv.DictReader(f) if r["loss"]]
    quarter = len(losses) // 4
    assert len(losses) > 100
    assert np.mean(losses[-quarter:]) < 0.8 * np.mean(losses[:quarter])


def test_denormal_flushing_does_not_leak_into_scipy():
    # With flush-to-zero left on, cKDTree segfaults on a degenerate cloud (a line).
    from sslnbv.geometry.cloud import statistical_outlier_removal
    from sslnbv.learning.network import build_network, predict_ig

    cfg = ssl_config("tiny").network
    net = build_network(cfg, 33, torch.device("cpu"), torch.Generator().manual_seed(0))
    predict_ig(net, np.zeros((cfg.n_points, 3), np.float32), np.zeros(33, bool),
               torch.device("cpu"))
    line = np.c_[0.01 * np.arange(50), np.zeros(50), np.zeros(50)]
    assert len(statistical_outlier_removal(np.r_[line, [[5.0, 5.0, 5.0]]], 5, 1.0)) == 50


def test_training_in_emulated_bf16_is_warned_of(tmp_path, toy_objs, caplog):
    """--precision bf16 where the hardware has no native bf16 trains ten times slower
    for the same arithmetic: the run says so; with native bf16 it stays quiet."""
    from dataclasses import replace

    from sslnbv.geometry.camera import CameraIntrinsics
    from sslnbv.learning.config import TrainSpec
    from sslnbv.learning.network import bf16_is_fast, pick_device
    from sslnbv.learning.train import train_method
    from sslnbv.world.scenarios import get_scenario

    world = replace(get_scenario("s1"), camera=CameraIntrinsics(160, 120),
                    plants=tuple(toy_objs), folds=((toy_objs[0],),))
    with caplog.at_level("WARNING", logger="sslnbv.learning.train"):
        train_method(TrainSpec(preset="tiny", iterations=2, precision="bf16"), world,
                     tmp_path / "bf16")
    assert ("emulated" in caplog.text) == (not bf16_is_fast(pick_device()))
    caplog.clear()
    with caplog.at_level("WARNING", logger="sslnbv.learning.train"):
        train_method(TrainSpec(preset="tiny", iterations=2, precision="auto"), world,
                     tmp_path / "auto")
    assert "emulated" not in caplog.text
