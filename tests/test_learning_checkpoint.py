"""Checkpoints: atomic writes, round trip, clear errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sslnbv.learning.buffer import ReplayBuffer
from sslnbv.learning.checkpoint import (
    FORMAT_VERSION,
    config_dict,
    load_checkpoint,
    network_from_checkpoint,
    restore_rng_states,
    rng_states,
    save_checkpoint,
)
from sslnbv.learning.config import ssl_config
from sslnbv.learning.network import bf16_is_fast, build_network, resolve_precision


def _payload():
    cfg = ssl_config("tiny")
    gen = torch.Generator().manual_seed(0)
    net = build_network(cfg.network, 5, torch.device("cpu"), gen)
    buf = ReplayBuffer(4, cfg.network.n_points, 5)
    buf.add(np.ones((cfg.network.n_points, 3)), np.zeros(5), np.zeros(5), np.ones(5))
    rng = np.random.default_rng(1)
    rng.random(3)
    return net, rng, {
        "format": FORMAT_VERSION, "method": "sslnbv", "n_candidates": 5,
        "network_config": config_dict(cfg.network), "train_config": config_dict(cfg),
        "model": net.state_dict(), "optimizer": torch.optim.Adam(net.parameters()).state_dict(),
        "scheduler": None, "buffer": buf.state_dict(),
        "rng": rng_states({"act": rng}, gen), "iteration": 3, "epsilon": 0.5,
        "annotations": 3, "wall_time_s": 1.0, "extra": {"history": [1, 2]},
    }


def test_round_trip(tmp_path):
    net, rng, payload = _payload()
    path = save_checkpoint(tmp_path / "run" / "checkpoint.pt", payload)
    assert [p.name for p in path.parent.iterdir()] == ["checkpoint.pt"]  # no temp left
    ckpt = load_checkpoint(path)
    assert ckpt["iteration"] == 3 and ckpt["extra"]["history"] == [1, 2]
    loaded = network_from_checkpoint(ckpt, torch.device("cpu"))
    for k, v in net.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v)
    expected = rng.random(4)
    fresh, gen = np.random.default_rng(99), torch.Generator()
    restore_rng_states(ckpt["rng"], {"act": fresh}, gen)
    assert np.array_equal(fresh.random(4), expected)
    buf = ReplayBuffer(4, net.cfg.n_points, 5)
    buf.load_state_dict(ckpt["buffer"])
    assert len(buf) == 1


def test_a_bf16_network_runs_in_bf16_only_where_the_hardware_has_it():
    """Trained in bf16, a network predicts in bf16 on a CPU with AMX / AVX512-BF16 and in
    fp32 on one without, where bf16 is emulated at a tenth of the speed."""
    _, _, payload = _payload()
    payload["network_config"]["precision"] = "bf16"
    cpu = torch.device("cpu")
    net = network_from_checkpoint(payload, cpu)
    assert resolve_precision(net.cfg.precision, cpu) == ("bf16" if bf16_is_fast(cpu) else "fp32")
    payload["network_config"]["precision"] = "fp32"
    assert network_from_checkpoint(payload, cpu).cfg.precision == "fp32"


def test_write_is_atomic(tmp_path, monkeypatch):
    _, _, payload = _payload()
    path = save_checkpoint(tmp_path / "checkpoint.pt", payload)
    before = path.read_bytes()

    def crash(*args, **kwargs):
        raise KeyboardInterrupt("killed mid-write")

    monkeypatch.setattr(torch, "save", crash)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, dict(payload, iteration=99))
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]


def test_missing_and_corrupt_are_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        load_checkpoint(tmp_path / "nope.pt")
    _, _, payload = _payload()
    path = save_checkpoint(tmp_path / "checkpoint.pt", payload)
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(ValueError, match="corrupt or truncated"):
        load_checkpoint(path)
    torch.save({"model": {}}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not an sslnbv checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    with pytest.raises(ValueError, match="lacks"):
        save_checkpoint(tmp_path / "x.pt", {"model": {}})
