"""The fast paths of training against their references: fused Adam against the
per-parameter loop, the self-attention's fused residual against its literal form, and
the overlapped online loop (collection beside learning) against the sequential one."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from sslnbv.learning.checkpoint import load_checkpoint
from sslnbv.learning.config import ssl_config
from sslnbv.learning.losses import weak_loss
from sslnbv.learning.network import SelfAttention, build_network
from sslnbv.learning.online import train_sslnbv
from sslnbv.learning.trainer import make_optimizer
from test_learning_fakes import fake_factory

CPU = torch.device("cpu")


def _net_and_batch(preset: str = "tiny", b: int = 4):
    cfg = ssl_config(preset, network={"precision": "fp32"})
    net = build_network(cfg.network, 6, CPU, torch.Generator().manual_seed(0))
    gen = torch.Generator().manual_seed(1)
    points = torch.randn(b, cfg.network.n_points, 3, generator=gen)
    view_state = (torch.rand(b, 6, generator=gen) < 0.3).float()
    target = torch.rand(b, 6, generator=gen)
    mask = torch.zeros(b, 6)
    mask[torch.arange(b), torch.arange(b) % 6] = 1
    return cfg, net, (points, view_state, target, mask)


def _steps(fused: bool, n: int = 3) -> tuple[list[float], dict[str, torch.Tensor]]:
    cfg, net, (points, view_state, target, mask) = _net_and_batch()
    optimizer, _ = make_optimizer(net, cfg.lr, cfg.weight_decay, 0, cfg.lr_gamma, fused=fused)
    net.train()
    losses = []
    for _ in range(n):
        loss = weak_loss(net(points, view_state), target, mask)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    return losses, {k: v.clone() for k, v in net.state_dict().items()}


def test_fused_adam_is_the_reference_update():
    """The default (fused) Adam and the per-parameter loop: the same update of random
    gradients; and on the network the same losses over three steps and the same weights,
    within float32 rounding. (Biases that feed a BatchNorm have an analytic gradient of
    zero, so Adam scales rounding noise there to steps of about lr: those are left out.)"""
    cfg, net, _ = _net_and_batch()
    optimizer, _ = make_optimizer(net, cfg.lr, cfg.weight_decay, 0, cfg.lr_gamma)
    assert optimizer.param_groups[0]["fused"] is True  # the CPU default
    gen = torch.Generator().manual_seed(2)
    params = {f: [torch.randn(s, generator=torch.Generator().manual_seed(3))
                  for s in ((7, 5), (5,), (3, 2, 4))] for f in (False, True)}
    grads = [[torch.randn(p.shape, generator=gen) for p in params[False]] for _ in range(3)]
    for fused, ps in params.items():
        for p in ps:
            p.requires_grad_(True)
        opt = torch.optim.Adam(ps, lr=1e-3, weight_decay=1e-6, fused=fused, foreach=False)
        for step in grads:
            for p, g in zip(ps, step, strict=True):
                p.grad = g.clone()
            opt.step()
    for a, b in zip(params[False], params[True], strict=True):
        torch.testing.assert_close(b, a, rtol=1e-6, atol=1e-7)
    loss_ref, ref = _steps(fused=False)
    loss_fused, fused = _steps(fused=True)
    assert loss_fused == pytest.approx(loss_ref, rel=1e-5)
    for k in ref:
        if k.endswith(".weight"):
            torch.testing.assert_close(fused[k], ref[k], rtol=1e-4, atol=1e-5, msg=k)


def test_attention_residual_is_gamma_times_attention_plus_input():
    torch.manual_seed(0)
    att = SelfAttention(20)
    with torch.no_grad():
        att.gamma.fill_(0.7)
    per_point, shared = torch.randn(3, 9, 14, requires_grad=True), torch.randn(3, 1, 6)
    out = att(per_point, shared)
    x = torch.cat([per_point, shared.expand(-1, 9, -1)], dim=-1)
    f, g, h = (torch.relu(conv(x)) for conv in (att.f, att.g, att.h))
    ref = 0.7 * torch.softmax(g @ f.transpose(1, 2), dim=-1) @ h + x
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-6)
    grad = torch.randn_like(out)
    (d_out,) = torch.autograd.grad(out, per_point, grad)
    (d_ref,) = torch.autograd.grad(ref, per_point, grad)
    torch.testing.assert_close(d_out, d_ref, rtol=1e-5, atol=1e-6)


def _losses(out_dir) -> list[float]:
    with open(out_dir / "metrics.csv", newline="") as fh:
        return [float(r["loss"]) if r["loss"] else np.nan for r in csv.DictReader(fh)]


def _run(tmp_path, name: str, seed: int, **overrides):
    cfg = ssl_config("tiny", iterations=20, checkpoint_every=7, **overrides)
    path = train_sslnbv(cfg, fake_factory, tmp_path / name, rng_seed=seed, device=CPU)
    return _losses(tmp_path / name), load_checkpoint(path)["model"]


def test_overlap_without_greedy_choices_is_the_sequential_run(tmp_path):
    """With epsilon = 1 no choice reads the network, so the one-step-stale actor changes
    nothing: the overlapped run makes the sequential run's updates, loss for loss and
    weight for weight (checkpoints every 7 iterations drain the learner mid-run)."""
    eps = {"eps_ini": 1.0, "eps_min": 1.0}
    seq, seq_model = _run(tmp_path, "seq", 3, **eps)
    ovl, ovl_model = _run(tmp_path, "ovl", 3, overlap=True, **eps)
    np.testing.assert_array_equal(np.isnan(seq), np.isnan(ovl))
    np.testing.assert_allclose(ovl, seq, rtol=0, atol=0, equal_nan=True)
    for k in seq_model:
        assert torch.equal(ovl_model[k], seq_model[k]), k


@pytest.mark.slow  # eight training runs: a learning curve over three seeds
def test_overlapped_run_is_deterministic_and_learns_like_the_sequential_one(tmp_path):
    """Same seed, same overlapped run; and paired over seeds (the paper's epsilon, so the
    stale actor does change some choices) its learning curve stays the sequential one's:
    the mean loss per seed within 30 %, and no worse on average over the seeds."""
    a, a_model = _run(tmp_path, "a", 5, overlap=True)
    b, b_model = _run(tmp_path, "b", 5, overlap=True)
    np.testing.assert_array_equal(a, b)
    assert all(torch.equal(a_model[k], b_model[k]) for k in a_model)
    seq_mean, ovl_mean = [], []
    for seed in (11, 12, 13):
        seq, _ = _run(tmp_path, f"s{seed}", seed)
        ovl, _ = _run(tmp_path, f"o{seed}", seed, overlap=True)
        assert np.isnan(seq).sum() == np.isnan(ovl).sum()  # training starts at the same step
        seq_mean.append(np.nanmean(seq))
        ovl_mean.append(np.nanmean(ovl))
    np.testing.assert_allclose(ovl_mean, seq_mean, rtol=0.3)
    assert np.mean(ovl_mean) <= 1.3 * np.mean(seq_mean)


@pytest.mark.slow  # the script in its own process, which imports torch
@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the fallback without CUDA")
def test_gpu_check_without_cuda_says_so_and_writes_nothing(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "gpu_check.py"
    out = tmp_path / "bench-gpu.json"
    done = subprocess.run([sys.executable, str(script), "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and "no CUDA" in done.stderr
    assert not out.exists()


def test_attention_gamma_gradient_is_autograds():
    """The residual's hand-written backward against autograd's generic one (gamma too)."""
    torch.manual_seed(1)
    att = SelfAttention(20)
    with torch.no_grad():
        att.gamma.fill_(-0.3)
    per_point, shared = torch.randn(3, 9, 14, requires_grad=True), torch.randn(3, 1, 6)
    grad = torch.randn(3, 9, 20)
    out = att(per_point, shared)
    d_gamma, d_pp = torch.autograd.grad(out, (att.gamma, per_point), grad)
    x = torch.cat([per_point, shared.expand(-1, 9, -1)], dim=-1)
    f, g, h = (torch.relu(conv(x)) for conv in (att.f, att.g, att.h))
    ref = att.gamma * (torch.softmax(g @ f.transpose(1, 2), dim=-1) @ h) + x
    r_gamma, r_pp = torch.autograd.grad(ref, (att.gamma, per_point), grad)
    torch.testing.assert_close(d_gamma, r_gamma, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(d_pp, r_pp, rtol=1e-5, atol=1e-6)
