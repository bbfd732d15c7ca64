"""Averaging a run's snapshots (SWA): the mean weights, BatchNorm measured on the replay
buffer, a checkpoint that plans."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

from sslnbv.learning.averaging import average_checkpoints
from sslnbv.learning.buffer import ReplayBuffer
from sslnbv.learning.checkpoint import load_checkpoint, network_from_checkpoint
from sslnbv.learning.config import ssl_config
from sslnbv.learning.online import train_sslnbv
from sslnbv.learning.trainer import snapshot_name
from sslnbv.planners.base import make_planner
from test_learning_fakes import FakeCycle


@pytest.fixture(scope="module")
def snapshots(tmp_path_factory):
    """A tiny run's networks after 4 and 8 iterations (8 samples: two batches of 4)."""
    run = tmp_path_factory.mktemp("run")
    train_sslnbv(ssl_config("tiny", iterations=8, snapshot_at=(4, 8)), FakeCycle, run, 0)
    return [run / snapshot_name(4), run / snapshot_name(8)]


def test_the_average_is_the_mean_network_with_its_own_batchnorm(snapshots, tmp_path):
    out = tmp_path / "swa.pt"
    result = average_checkpoints(snapshots, out)
    assert [s["iteration"] for s in result["averaged_from"]] == [4, 8]
    assert result["batchnorm_samples"] == 8
    first, last = (load_checkpoint(p)["model"] for p in snapshots)
    averaged = load_checkpoint(out)
    for key in ("features.stem.weight", "mlp2.2.linear.bias"):
        assert not torch.equal(first[key], last[key])
        assert torch.allclose(averaged["model"][key], (first[key] + last[key]) / 2)
    assert averaged["iteration"] == 8
    assert averaged["provenance"]["averaged_from"] == result["averaged_from"]

    # The first BatchNorm's statistics: the mean over the buffer's two batches of each
    # batch's mean and unbiased variance of that layer's input, under the averaged weights.
    net = network_from_checkpoint(averaged, torch.device("cpu"))
    bn = net.features.preps[1].bn
    seen = []
    bn.register_forward_hook(lambda module, args, output: seen.append(args[0].float()))
    buffer = ReplayBuffer(16, net.cfg.n_points, net.n_candidates)
    buffer.load_state_dict(averaged["buffer"])
    net.train()
    with torch.no_grad():
        for start in (0, 4):
            batch = buffer.get(np.arange(start, start + 4))
            net(batch.points, batch.view_state)
    means = torch.stack([x.mean(dim=0) for x in seen]).mean(dim=0)
    variances = torch.stack([x.var(dim=0) for x in seen]).mean(dim=0)
    stats = averaged["model"]
    assert torch.allclose(stats["features.preps.1.bn.running_mean"], means, atol=1e-4)
    assert torch.allclose(stats["features.preps.1.bn.running_var"], variances, rtol=1e-3,
                          atol=1e-5)
    assert not torch.allclose(stats["features.preps.1.bn.running_mean"],
                              last["features.preps.1.bn.running_mean"], atol=1e-4)

    planner, rng = make_planner("sslnbv", checkpoint=out), np.random.default_rng(1)
    cycle = FakeCycle(rng)
    planner.reset(cycle, rng)
    pred = planner.predict(cycle.reset(0))
    assert pred.shape == (6,) and np.isfinite(pred).all()


def test_averaging_refuses_one_checkpoint_and_other_runs(snapshots, tmp_path):
    with pytest.raises(ValueError, match="at least two"):
        average_checkpoints(snapshots[:1], tmp_path / "a.pt")
    with pytest.raises(ValueError, match=f"out {tmp_path} is a folder"):
        average_checkpoints(snapshots, tmp_path)
    other = tmp_path / "other"
    five_views = functools.partial(FakeCycle, n_candidates=5)
    train_sslnbv(ssl_config("tiny", iterations=4), five_views, other, 0)
    with pytest.raises(ValueError, match="differ in n_candidates"):
        average_checkpoints([snapshots[0], other / "checkpoint.pt"], tmp_path / "b.pt")
    assert not (tmp_path / "b.pt").exists()
    with pytest.raises(ValueError, match="no replay buffer"):
        average_checkpoints(["s1-fold1", "s1-fold1"], tmp_path / "c.pt")
