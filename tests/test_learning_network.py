"""The PC-NBV network: channel progression, size, equivariances, point sampling."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from sslnbv.learning.config import ssl_config
from sslnbv.learning.network import (
    DenseEdgeConv,
    build_network,
    count_parameters,
    gather_neighbours,
    knn_indices,
    max_over_points,
    pick_device,
    predict_ig,
    sample_points,
)

CPU = torch.device("cpu")


def _net(preset: str = "tiny", m: int = 33, seed: int = 0):
    cfg = ssl_config(preset).network
    return build_network(cfg, m, CPU, torch.Generator().manual_seed(seed)), cfg


def test_paper_channel_progression_and_size():
    net, cfg = _net("paper")
    shapes: dict[str, tuple[int, ...]] = {}

    def record(name):
        def hook(module, args, out):
            shapes[name] = tuple(out.shape)  # returns None: the output is left alone
        return hook

    for i, block in enumerate(net.features.blocks):
        block.register_forward_hook(record(f"dense{i}"))
    for i, prep in enumerate(net.features.preps):
        prep.register_forward_pre_hook(
            lambda module, args, i=i: shapes.__setitem__(f"in{i}", tuple(args[0].shape)))
    net.features.register_forward_hook(record("F0"))
    net.attention.register_forward_hook(record("F2"))
    net.eval()
    with torch.inference_mode():
        out = net(torch.randn(2, 512, 3), torch.zeros(2, 33))
    assert out.shape == (2, 33)
    # each dense block adds 3 x 12 channels to its 24-channel input: 60 out
    assert [shapes[f"dense{i}"][-1] for i in range(4)] == [60] * 4
    progression = [shapes[f"in{i}"][-1] for i in range(4)] + [shapes["F0"][-1]]
    assert progression == [24, 84, 144, 204, 264] and shapes["F0"] == (2, 512, 264)
    assert shapes["F2"] == (2, 512, 264 + 264 + 33)
    assert net.attention.f.out_features == 561 // 4 == 140
    assert net.attention.h.out_features == 561
    assert net.attention.gamma.item() == 0.0
    n = count_parameters(net)
    print(f"PC-NBV parameters (M=33, paper preset): {n:,}")
    assert 3.7e6 < n < 3.9e6


@pytest.mark.parametrize("preset", ["paper", "tiny"])
def test_fast_dense_edgeconv_equals_the_literal_one(preset):
    net, cfg = _net(preset)
    net.train()  # BatchNorm in batch-statistics mode: the same in both paths
    x = torch.randn(2, cfg.n_points, cfg.prep_channels, generator=torch.Generator().manual_seed(1))
    for block in net.features.blocks:
        torch.testing.assert_close(block(x), block.forward_reference(x), rtol=1e-4, atol=1e-4)


def _block(c: int, growth: int, layers: int, k: int, bn: bool, seed: int) -> DenseEdgeConv:
    """A dense EdgeConv block with BatchNorm affines and running statistics away from
    their initial 1 and 0, so that every term of the BatchNorm forward and backward counts."""
    block = DenseEdgeConv(c, growth, layers, k, bn)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, buf in [*block.named_parameters(), *block.named_buffers()]:
            if name.endswith(("bn.weight", "running_var")):
                buf.uniform_(0.5, 1.5, generator=gen)
            elif name.endswith(("bn.bias", "running_mean")):
                buf.uniform_(-0.5, 0.5, generator=gen)
    return block


def _grads_and_state(block: DenseEdgeConv) -> dict[str, torch.Tensor]:
    return {**{f"{n}.grad": p.grad for n, p in block.named_parameters()},
            **dict(block.named_buffers())}


@pytest.mark.parametrize(("c", "growth", "layers", "k", "bn", "training"), [
    (5, 4, 3, 3, True, True),
    (6, 3, 2, 4, True, False),
    (4, 5, 1, 5, False, True),  # one layer: linear, no BatchNorm
    (7, 4, 4, 6, False, True),
    (8, 6, 3, 7, True, True),
    (8, 6, 3, 7, True, False),
])
def test_fused_dense_edgeconv_equals_the_eager_one(c, growth, layers, k, bn, training):
    """Forward, every gradient and the BatchNorm running statistics of the fused CPU
    kernels against PyTorch autograd through the eager path (and the literal one)."""
    fused = _block(c, growth, layers, k, bn, seed=c).train(training)
    eager, literal = copy.deepcopy(fused), copy.deepcopy(fused)
    gen = torch.Generator().manual_seed(k)
    x = torch.randn(3, 24, c, generator=gen)
    x_fused, x_eager = x.clone().requires_grad_(), x.clone().requires_grad_()
    out = fused.forward_fused(x_fused)
    expected = eager.forward_eager(x_eager)
    torch.testing.assert_close(out, expected, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(out, literal.forward_reference(x), rtol=1e-5, atol=1e-5)
    grad = torch.randn(out.shape, generator=gen)
    out.backward(grad)
    expected.backward(grad)
    torch.testing.assert_close(x_fused.grad, x_eager.grad, rtol=1e-5, atol=1e-5)
    got, want = _grads_and_state(fused), _grads_and_state(eager)
    assert got.keys() == want.keys()
    # fp32 rounding of sums over the block's edges: absolute, in units of its largest
    # gradient (a linear bias ahead of training BatchNorm has gradient 0 up to that noise)
    scale = max(float(p.grad.abs().max()) for p in eager.parameters())
    for name in want:
        torch.testing.assert_close(got[name], want[name], rtol=1e-5, atol=2e-6 * scale,
                                   msg=lambda m, name=name: f"{name}: {m}")


def test_fused_batchnorm_momentum_none_is_the_cumulative_average():
    """``recompute_batchnorm`` sets momentum None after resetting the statistics: every
    batch then counts the same, as in ``nn.BatchNorm1d``."""
    fused = _block(6, 4, 3, 5, True, seed=1).train()
    for bn in (conv.bn for conv in fused.convs if conv.bn is not None):
        bn.reset_running_stats()
        bn.momentum = None
    eager = copy.deepcopy(fused)
    gen = torch.Generator().manual_seed(2)
    with torch.no_grad():
        for _ in range(3):
            x = torch.randn(2, 20, 6, generator=gen) * 2 + 1
            fused.forward_fused(x)
            eager.forward_eager(x)
    assert int(fused.convs[0].bn.num_batches_tracked) == 3
    for (name, got), want in zip(fused.named_buffers(), eager.buffers(), strict=True):
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6, msg=name)


def test_fused_dense_edgeconv_under_bf16_autocast_matches_the_eager_dtype():
    """The fused block computes in fp32 and returns the input's dtype, as the eager one
    does under autocast; the two differ by bf16 rounding only. For the gradient that
    includes the max's choice among close neighbours (and bf16 ties, which torch.amax
    splits), so it is compared as a whole: 1-6 % apart on these seeds."""
    block = _block(8, 4, 3, 4, True, seed=3).train()
    x = torch.randn(2, 32, 8, generator=torch.Generator().manual_seed(3)).bfloat16()
    outs, grads = [], []
    for forward in (block.forward_fused, block.forward_eager):
        xb = x.clone().requires_grad_()
        with torch.autocast("cpu", torch.bfloat16):
            out = forward(xb)
        out.float().square().sum().backward()
        outs.append(out)
        grads.append(xb.grad)
    assert outs[0].dtype == outs[1].dtype == grads[0].dtype == torch.bfloat16
    torch.testing.assert_close(outs[0].float(), outs[1].float(), rtol=0.05, atol=0.05)
    assert float((grads[0] - grads[1]).float().norm() / grads[1].float().norm()) < 0.15


def test_fused_training_step_equals_the_eager_one(monkeypatch):
    """A whole PCNBVNet (fp32, training mode): loss and every gradient."""
    net, cfg = _net("tiny", m=7, seed=5)
    net.train()
    eager = copy.deepcopy(net)
    gen = torch.Generator().manual_seed(6)
    points = torch.randn(4, cfg.n_points, 3, generator=gen) * 0.2
    view_state = (torch.rand(4, 7, generator=gen) < 0.3).float()
    target = torch.rand(4, 7, generator=gen)

    def loss_of(model):
        loss = (model(points, view_state) - target).square().mean()
        loss.backward()
        return loss.detach()

    loss = loss_of(net)
    monkeypatch.setattr(DenseEdgeConv, "forward", DenseEdgeConv.forward_eager)
    torch.testing.assert_close(loss, loss_of(eager), rtol=1e-5, atol=1e-6)
    scale = max(float(p.grad.abs().max()) for p in eager.parameters())  # as in the block test
    for (name, p), q in zip(net.named_parameters(), eager.parameters(), strict=True):
        torch.testing.assert_close(p.grad, q.grad, rtol=1e-4, atol=1e-5 * scale,
                                   msg=lambda m, name=name: f"{name}: {m}")


def test_knn_excludes_the_point_itself():
    x = torch.tensor([[[0.0], [1.0], [3.0], [7.0]]])
    idx = knn_indices(x, 2)
    assert [sorted(row) for row in idx[0].tolist()] == [[1, 2], [0, 2], [0, 1], [1, 2]]
    # a duplicate of a point is its neighbour, the point itself never is
    dup = knn_indices(torch.tensor([[[0.0], [0.0], [5.0]]]), 1)[0, :, 0].tolist()
    assert dup[:2] == [1, 0]


def test_knn_matches_a_brute_force_choice():
    x = torch.randn(2, 64, 5, generator=torch.Generator().manual_seed(3))
    idx = knn_indices(x, 6)
    d = ((x[:, :, None] - x[:, None]) ** 2).sum(-1) + torch.eye(64) * 1e9
    expected = d.argsort(dim=-1)[..., :6]
    assert torch.equal(idx.sort(dim=-1).values, expected.sort(dim=-1).values)


def _torch_knn_sets(x: torch.Tensor, k: int) -> torch.Tensor:
    """The CUDA branch's choice (cdist, topk), run on the CPU, as sorted index sets."""
    dist = torch.cdist(x.float(), x.float())
    dist.diagonal(dim1=-2, dim2=-1).fill_(torch.inf)
    return dist.topk(k, dim=-1, largest=False).indices.sort(dim=-1).values


@pytest.mark.parametrize(("n", "c", "k"), [(256, 16, 8), (100, 24, 16), (37, 3, 5)])
def test_knn_matches_the_torch_choice(n, c, k):
    x = torch.randn(3, n, c, generator=torch.Generator().manual_seed(n))
    idx = knn_indices(x, k).sort(dim=-1).values
    assert torch.equal(idx, _torch_knn_sets(x, k))


def test_knn_of_bf16_features_under_autocast_matches_the_torch_choice():
    x = torch.randn(2, 128, 16, generator=torch.Generator().manual_seed(5))
    with torch.autocast("cpu", torch.bfloat16):
        h = torch.nn.functional.linear(x, torch.eye(16))  # bf16, as a prep conv's output
        assert h.dtype == torch.bfloat16
        idx = knn_indices(h, 8)
    ref = _torch_knn_sets(h, 8)  # bf16 values tie more often: compare where no tie
    d = ((h.float()[:, :, None] - h.float()[:, None]) ** 2).sum(-1) + torch.eye(128) * 1e9
    kth, next_ = d.sort(dim=-1).values[..., 7], d.sort(dim=-1).values[..., 8]
    untied = kth < next_
    assert untied.float().mean() > 0.9
    assert torch.equal(idx.sort(dim=-1).values[untied], ref[untied])


def test_knn_with_few_finite_features_keeps_the_finite_neighbours():
    x = torch.full((1, 16, 2), torch.nan)
    x[0, [3, 9, 14]] = torch.tensor([[0.0, 0.0], [1.0, 0.0], [5.0, 0.0]])
    idx = knn_indices(x, 4)[0]
    assert idx.min() >= 0 and idx.max() < 16
    # the two finite others, then the documented fill: columns 0, 1
    assert sorted(idx[3].tolist()) == [0, 1, 9, 14]
    assert sorted(idx[9].tolist()) == [0, 1, 3, 14]


def test_knn_of_nan_features_stays_in_range():
    x = torch.randn(2, 16, 3, generator=torch.Generator().manual_seed(4))
    x[0, 5] = torch.nan  # one point of a diverged network's features, then all of them
    x[1] = torch.nan
    idx = knn_indices(x, 4)
    assert idx.min() >= 0 and idx.max() < 16
    gather_neighbours(x, idx)  # garbage indices would fail here or read other clouds


def test_max_over_points_has_amax_value_and_a_subgradient_of_it():
    x = torch.randn(3, 50, 7, generator=torch.Generator().manual_seed(8))
    x[1, [4, 9], 2] = x[1].max() + 1  # a tie
    grad = torch.randn(3, 7, generator=torch.Generator().manual_seed(9))
    grads = []
    for pool in (max_over_points, lambda t: t.amax(dim=1)):
        leaf = x.clone().requires_grad_()
        value = pool(leaf)
        value.backward(grad)
        torch.testing.assert_close(value, x.amax(dim=1), rtol=0, atol=0)
        grads.append(leaf.grad)
    mine, amax_grad = grads
    tied = torch.zeros_like(x, dtype=torch.bool)
    tied[1, :, 2] = True
    torch.testing.assert_close(mine[~tied], amax_grad[~tied], rtol=0, atol=0)
    col = mine[1, :, 2]  # all of the tie's gradient on one of the two maxima
    assert torch.isclose(col.sum(), grad[1, 2]) and col.count_nonzero() == 1
    assert col[4] != 0 or col[9] != 0
    assert max_over_points(x, keepdim=True).shape == (3, 1, 7)


def test_attention_on_shared_columns_equals_attention_on_tiled_input():
    net, _ = _net("tiny", m=7)
    att = net.attention
    with torch.no_grad():
        att.gamma.fill_(0.7)  # trained nets have gamma != 0
    gen = torch.Generator().manual_seed(4)
    per_point, shared = torch.randn(2, 32, 40, generator=gen), torch.randn(2, 1, 47, generator=gen)
    x = torch.cat([per_point, shared.expand(-1, 32, -1)], dim=-1)
    f, g, h = (torch.relu(conv(x)) for conv in (att.f, att.g, att.h))
    literal = 0.7 * torch.softmax(g @ f.transpose(1, 2), dim=-1) @ h + x
    torch.testing.assert_close(att(per_point, shared), literal, rtol=1e-5, atol=1e-5)


def test_output_ignores_point_order_and_depends_on_view_state():
    net, cfg = _net("tiny", m=6)
    net.eval()
    gen = torch.Generator().manual_seed(2)
    p = torch.randn(1, cfg.n_points, 3, generator=gen)
    v = torch.zeros(1, 6)
    with torch.inference_mode():
        out = net(p, v)
        torch.testing.assert_close(net(p[:, torch.randperm(cfg.n_points, generator=gen)], v),
                                   out, rtol=1e-5, atol=1e-5)
        v2 = v.clone()
        v2[0, 3] = 1
        assert not torch.allclose(net(p, v2), out)


def test_init_uses_the_given_generator_only():
    a, _ = _net("tiny", seed=3)
    torch.manual_seed(123)
    b, _ = _net("tiny", seed=3)
    c, _ = _net("tiny", seed=4)
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_sample_points():
    rng = np.random.default_rng(0)
    cloud = rng.normal(size=(1000, 3))
    s = sample_points(cloud, 512, rng)
    assert s.shape == (512, 3) and s.dtype == np.float32
    rows = {tuple(r) for r in cloud.astype(np.float32)}
    assert all(tuple(r) in rows for r in s)
    assert len({tuple(r) for r in s}) == 512  # no repeats when n >= n_points
    small = sample_points(cloud[:10], 64, rng)  # with replacement
    assert small.shape == (64, 3) and len({tuple(r) for r in small}) <= 10
    assert np.array_equal(sample_points(np.zeros((0, 3)), 8, rng), np.zeros((8, 3)))


def test_predict_ig_keeps_mode_and_device():
    net, cfg = _net("tiny", m=5)
    net.train()
    out = predict_ig(net, np.zeros((cfg.n_points, 3)), np.zeros(5, bool), CPU)
    assert out.shape == (5,) and net.training
    assert pick_device().type in ("cpu", "cuda")


def test_batched_prediction_equals_the_single_ones():
    net, cfg = _net("tiny", m=5)
    rng = np.random.default_rng(6)
    points = rng.normal(size=(3, cfg.n_points, 3)).astype(np.float32)
    visited = rng.random((3, 5)) < 0.4
    batch = predict_ig(net, points, visited, CPU)
    assert batch.shape == (3, 5) and batch.dtype == np.float32
    single = np.stack([predict_ig(net, p, v, CPU) for p, v in zip(points, visited, strict=True)])
    np.testing.assert_allclose(batch, single, rtol=1e-5, atol=1e-6)
    assert not np.allclose(single[0], single[1])  # the states differ, so must their rows


def test_bf16_prediction_ranks_the_views_as_fp32_does():
    """bf16 autocast moves predictions by at most 2 % of their spread over the views, and
    the best view is the same wherever fp32's top two are further apart than that."""
    from dataclasses import replace

    net, cfg = _net("fast", seed=3)
    rng = np.random.default_rng(0)
    agree = 0
    for _ in range(12):
        cloud = rng.normal(size=(cfg.n_points, 3)) * [0.1, 0.1, 0.2] + [0, 0, 0.3]
        visited = rng.random(33) < 0.3
        net.cfg = replace(cfg, precision="fp32")
        p32 = predict_ig(net, cloud, visited, CPU)
        net.cfg = replace(cfg, precision="bf16")
        p16 = predict_ig(net, cloud, visited, CPU)
        assert p16.dtype == np.float32
        tol = 0.02 * (p32.max() - p32.min())
        assert np.abs(p16 - p32).max() <= tol
        top2 = np.sort(p32)[-2:]
        if top2[1] - top2[0] > 2 * tol:
            assert p16.argmax() == p32.argmax()
            agree += 1
    assert agree >= 6  # the check above did run


def test_precision_names():
    from sslnbv.learning.network import resolve_precision

    assert resolve_precision("fp32", CPU) == "fp32"
    assert resolve_precision("auto", CPU) in ("fp32", "bf16")
    with pytest.raises(ValueError, match="fp32, bf16, auto"):
        resolve_precision("fp16", CPU)


def test_a_trained_network_ranks_real_clouds_alike_in_bf16_and_fp32(make_cycle):
    """The shipped s1-fold1 network on the toy plant's accumulated clouds: bf16 keeps the
    ranking of the unvisited views (Spearman > 0.9 in every state, > 0.95 on average).
    It does not keep every argmax: the trained network's best views are close, and bf16
    moves predictions by several per cent of their spread."""
    from dataclasses import replace

    from scipy.stats import spearmanr

    from sslnbv.learning.checkpoint import load_checkpoint, network_from_checkpoint

    net = network_from_checkpoint(load_checkpoint("s1-fold1"), CPU).eval()
    cfg, rng = net.cfg, np.random.default_rng(0)
    rhos = []
    for seed in range(3):
        cycle = make_cycle(seed)
        state = cycle.reset(int(rng.integers(33)))
        for _ in range(4):
            points = sample_points(state.accumulated, cfg.n_points, rng)
            unvisited = ~state.visited
            net.cfg = replace(cfg, precision="fp32")
            p32 = predict_ig(net, points, state.visited, CPU)[unvisited]
            net.cfg = replace(cfg, precision="bf16")
            p16 = predict_ig(net, points, state.visited, CPU)[unvisited]
            assert not np.array_equal(p16, p32)  # bf16 did run
            rhos.append(spearmanr(p16, p32)[0])
            state = cycle.step(int(rng.choice(np.flatnonzero(unvisited))))
    assert min(rhos) > 0.9 and np.mean(rhos) > 0.95
