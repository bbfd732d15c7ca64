"""The PC-NBV network: channel progression, size, equivariances, point sampling."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sslnbv.learning.config import ssl_config
from sslnbv.learning.network import (
    build_network,
    count_parameters,
    gather_neighbours,
    knn_indices,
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


def test_knn_of_nan_features_stays_in_range():
    x = torch.randn(2, 16, 3, generator=torch.Generator().manual_seed(4))
    x[0, 5] = torch.nan  # one point of a diverged network's features, then all of them
    x[1] = torch.nan
    idx = knn_indices(x, 4)
    assert idx.min() >= 0 and idx.max() < 16
    gather_neighbours(x, idx)  # garbage indices would fail here or read other clouds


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
