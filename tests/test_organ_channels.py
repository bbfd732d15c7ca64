"""Organ channels of PC-NBV (issue #35): the segmenter's label of every fused point as an
input channel beside x, y, z, widening an xyz-only network without changing what it
predicts, checkpoints that say which channels they read, and evaluation with the
checkpoint's own segmenter."""

from __future__ import annotations

import copy
import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from conftest import assert_one_line_error, invoke
from sslnbv.env.cycle import ReconstructionCycle
from sslnbv.evaluation.crossval import segmentation_of
from sslnbv.evaluation.protocol import EvalConfig
from sslnbv.learning.augment import candidate_symmetry, rotate_batch, turn_points
from sslnbv.learning.buffer import ReplayBatch, ReplayBuffer
from sslnbv.learning.checkpoint import (
    checkpoint_meta,
    init_network,
    load_checkpoint,
    network_from_checkpoint,
)
from sslnbv.learning.config import NetworkConfig, ssl_config
from sslnbv.learning.network import (
    DenseEdgeConv,
    build_network,
    knn_indices,
    network_points,
    predict_ig,
    sample_points,
    with_input_organs,
)
from sslnbv.world.mesh import ORGANS
from sslnbv.world.scenarios import get_scenario
from sslnbv.world.segmenter import UNKNOWN, Capture, SimulatedSegmenter
from sslnbv.world.semantics import Segmentation
from test_beyond_protocol import TwoOrganSource

FRUIT, LEAF, STEM = (ORGANS.index(o) for o in ("fruit", "leaf", "stem"))
CPU = torch.device("cpu")


class OverlappingViews(TwoOrganSource):
    """TwoOrganSource's 40 points; view 0 sees points 0-29, view 1 points 20-39, so view
    1's points 20-29 are already in P^a and only 30-39 are fused."""

    def __init__(self) -> None:
        super().__init__()
        self.views = [np.r_[0:30], np.r_[20:40]]


class ByCall:
    """Labels a whole capture by the order of the calls: fruit, then leaf, then stem. Its
    labels are not the truth, so a channel that equals them comes from the segmenter."""

    def __init__(self) -> None:
        self.calls = 0

    def segment(self, capture: Capture) -> np.ndarray:
        organ = (FRUIT, LEAF, STEM)[min(self.calls, 2)]
        self.calls += 1
        return np.full(len(capture.points), organ)


def _tiny(**network) -> NetworkConfig:
    return replace(ssl_config("tiny").network, **network)


def _rows(points: np.ndarray, cloud: np.ndarray) -> np.ndarray:
    """Index in ``cloud`` of each row of ``points`` by its coordinates."""
    dist, idx = cKDTree(cloud).query(points[:, :3])
    assert dist.max() < 1e-6
    return idx


# -- the channel: the segmenter's label of each fused point ----------------------------------
def test_the_channel_is_the_segmenters_label_of_each_fused_point():
    cycle = ReconstructionCycle(OverlappingViews(), 2, segmenter=ByCall())
    cycle.reset(0)
    state = cycle.step(1)
    assert len(state.accumulated) == 40  # view 1 fused its 10 new points only
    organs = state.accumulated_organs()
    # view 0's 30 points keep view 0's labels (fruit), view 1's new ones view 1's (leaf)
    np.testing.assert_array_equal(organs, [FRUIT] * 30 + [LEAF] * 10)
    cfg = _tiny(n_points=64, input_organs=("fruit",))
    points = network_points(state, cfg, np.random.default_rng(3))
    assert points.shape == (64, 4)
    want = (organs[_rows(points, state.accumulated)] == FRUIT).astype(np.float32)
    np.testing.assert_array_equal(points[:, 3], want)
    assert 0 < want.mean() < 1
    xyz = network_points(state, replace(cfg, input_organs=()), np.random.default_rng(3))
    np.testing.assert_array_equal(points[:, :3], xyz)  # the same draws either way


def test_a_capture_the_segmenter_cannot_label_is_unknown_in_the_channel():
    class FirstOnly(ByCall):
        def segment(self, capture: Capture) -> np.ndarray | None:
            labels = super().segment(capture)
            return labels if self.calls == 1 else None

    cycle = ReconstructionCycle(OverlappingViews(), 2, segmenter=FirstOnly())
    cycle.reset(0)
    organs = cycle.step(1).accumulated_organs()
    np.testing.assert_array_equal(organs, [FRUIT] * 30 + [UNKNOWN] * 10)
    cfg = _tiny(n_points=40, input_organs=("fruit", "leaf"))
    rows = network_points(cycle.state, cfg, np.random.default_rng(0))
    idx = _rows(rows, cycle.state.accumulated)
    np.testing.assert_array_equal(rows[:, 3], idx < 30)  # unknown: 0 in every channel
    assert not rows[:, 4].any()


def test_the_channel_follows_its_point_through_the_simulated_sensors_voxel_filter(
        toy, toy_gt, small_s1):
    """The real pipeline: each capture filtered and voxel-downsampled, then segmented by
    the simulated segmenter (noise 0.3), then fused. The channel of a fused point is the
    label the segmenter gave that point in its capture: the noisy one, not the truth."""
    from sslnbv.world.ground_truth import ground_truth_organs
    from sslnbv.world.sources import SimulatedSource

    organs_gt = ground_truth_organs(toy, toy_gt, small_s1.processing.voxel_size_m)
    rng = np.random.default_rng(0)
    source = SimulatedSource(toy, small_s1, small_s1.sample_placement(rng), rng, toy_gt,
                             organs_gt)
    cycle = ReconstructionCycle(source, 3, segmenter=SimulatedSegmenter(label_noise=0.3),
                                segment_seed=5)
    cycle.reset(0)
    cycle.step(11)
    state = cycle.step(22)
    organs = state.accumulated_organs()
    expected = np.concatenate([cycle.segmentation(v)[idx]
                               for v, idx in zip(state.history, state.fused, strict=True)])
    np.testing.assert_array_equal(organs, expected)
    truth = cycle.ground_truth_organs[cKDTree(cycle.ground_truth).query(state.accumulated)[1]]
    assert 0.25 < (organs != truth).mean() < 0.35  # the segmenter's errors reach the channel
    cfg = _tiny(n_points=256, input_organs=("stem",))
    points = network_points(state, cfg, np.random.default_rng(1))
    np.testing.assert_array_equal(points[:, 3],
                                  organs[_rows(points, state.accumulated)] == STEM)


def test_sampling_symmetry_and_replay_keep_the_channel_with_its_point():
    rng = np.random.default_rng(0)
    cloud = np.c_[rng.normal(size=(50, 3)), rng.integers(0, 2, 50)]
    drawn = sample_points(cloud, 80, np.random.default_rng(1))  # with replacement
    np.testing.assert_array_equal(drawn[:, :3], sample_points(cloud[:, :3], 80,
                                                              np.random.default_rng(1)))
    np.testing.assert_array_equal(drawn[:, 3], cloud[_rows(drawn, cloud[:, :3]), 3])
    assert sample_points(np.zeros((0, 4)), 5, rng).shape == (5, 4)
    sym = candidate_symmetry(get_scenario("s1").candidates())
    turned = turn_points(drawn, sym, 3, True)
    np.testing.assert_array_equal(turned[:, 3], drawn[:, 3])
    np.testing.assert_allclose(turned[:, :3], turn_points(drawn[:, :3], sym, 3, True))
    batch = ReplayBatch(torch.as_tensor(drawn[None]), torch.zeros(1, 33), torch.zeros(1, 33),
                        torch.zeros(1, 33))
    rotated = rotate_batch(batch, sym, np.random.default_rng(2))
    torch.testing.assert_close(rotated.points[..., 3], batch.points[..., 3], rtol=0, atol=0)
    buffer = ReplayBuffer(4, 80, 33, point_dims=4)
    buffer.add(drawn, np.zeros(33), np.zeros(33), np.zeros(33))
    again = ReplayBuffer(4, 80, 33, point_dims=4)
    again.load_state_dict(buffer.state_dict())
    np.testing.assert_array_equal(again.points[0], drawn)
    with pytest.raises(ValueError, match=r"point channels\) = \(4, 80, 33, 4\)"):
        ReplayBuffer(4, 80, 33).load_state_dict(buffer.state_dict())


# -- the network: widened from xyz, the same predictions ------------------------------------
def _inputs(cfg: NetworkConfig, b: int = 3, m: int = 33, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    xyz = torch.randn(b, cfg.n_points, 3, generator=gen) * 0.2
    fruit = (torch.rand(b, cfg.n_points, 1, generator=gen) < 0.3).float()
    return xyz, torch.cat([xyz, fruit], dim=-1), (torch.rand(b, m, generator=gen) < 0.3).float()


@pytest.mark.parametrize("path", ["fused", "eager"])
def test_an_xyz_network_widened_with_a_channel_predicts_exactly_as_before(path, monkeypatch):
    cfg = _tiny()
    net = build_network(cfg, 33, CPU, torch.Generator().manual_seed(1))
    wide = with_input_organs(net, ("fruit",))
    assert wide.cfg.input_organs == ("fruit",) and wide.features.stem.in_features == 4
    assert not wide.features.stem.weight[:, 3].any()
    if path == "eager":
        monkeypatch.setattr(DenseEdgeConv, "forward", DenseEdgeConv.forward_eager)
    xyz, with_fruit, visited = _inputs(cfg)
    before = predict_ig(net, xyz.numpy(), visited.numpy(), CPU)
    torch.testing.assert_close(predict_ig(wide, with_fruit.numpy(), visited.numpy(), CPU),
                               before, rtol=0, atol=1e-6)
    wide.train(), net.train()  # and in training mode (batch statistics)
    torch.testing.assert_close(wide(with_fruit, visited), net(xyz, visited), rtol=0, atol=1e-6)
    with torch.no_grad():  # once the channel has weights, the fruit changes the prediction
        wide.features.stem.weight[:, 3] = 0.5
    wide.eval()
    assert not np.allclose(predict_ig(wide, with_fruit.numpy(), visited.numpy(), CPU), before,
                           atol=1e-4)


def test_the_first_blocks_neighbours_come_from_xyz_only_and_the_kernels_agree():
    cfg = _tiny(input_organs=("fruit", "leaf"))
    net = build_network(cfg, 33, CPU, torch.Generator().manual_seed(2)).eval()
    xyz, _, _ = _inputs(cfg)
    gen = torch.Generator().manual_seed(4)
    a = torch.cat([xyz, (torch.rand(*xyz.shape[:2], 2, generator=gen) < 0.5).float()], -1)
    b = torch.cat([xyz, (torch.rand(*xyz.shape[:2], 2, generator=gen) < 0.5).float()], -1)
    (xa, knn_a), (xb, knn_b) = net.features.embed(a), net.features.embed(b)
    assert knn_a is not None and knn_b is not None
    torch.testing.assert_close(knn_a, knn_b, rtol=0, atol=0)  # the labels move no neighbour
    assert not torch.allclose(xa, xb)  # but they reach the features
    block = net.features.blocks[0]
    idx = knn_indices(knn_a, block.k)
    assert not torch.equal(idx, knn_indices(xa, block.k))  # not xa's own neighbours
    fused, eager = block.forward_fused(xa, knn_a), block.forward_eager(xa, knn_a)
    torch.testing.assert_close(fused, eager, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(fused, block.forward_reference(xa, knn_a), rtol=1e-5, atol=1e-5)
    copy.deepcopy(net).train()(a, torch.zeros(3, 33)).sum().backward()  # trains as one


def test_points_of_the_wrong_width_are_refused_in_one_line():
    net = build_network(_tiny(input_organs=("fruit",)), 33, CPU, torch.Generator())
    with pytest.raises(ValueError, match=r"takes points of 4 channels \(x, y, z and its organ "
                                         r"channels\), got 3: draw them with network_points"):
        predict_ig(net, np.zeros((32, 3), np.float32), np.zeros(33, bool), CPU)
    with pytest.raises(ValueError, match="reads the organ channels fruit, not leaf"):
        with_input_organs(net, ("leaf",))
    with pytest.raises(ValueError, match="distinct organs"):
        NetworkConfig(input_organs=("fruit", "fruit"))


# -- checkpoints, training and evaluation ----------------------------------------------------
def test_an_xyz_checkpoint_loads_unchanged_and_widens_to_the_same_predictions(tiny_run):
    path = tiny_run / "checkpoint.pt"
    ckpt = load_checkpoint(path)
    del ckpt["network_config"]["input_organs"]  # as a checkpoint written before channels
    old = network_from_checkpoint(ckpt, CPU)
    assert old.cfg.input_organs == () and checkpoint_meta(ckpt).input_organs == ()
    wide = init_network(path, replace(old.cfg, input_organs=("stem",)), CPU)
    assert wide.cfg.input_organs == ("stem",)
    xyz, with_stem, visited = _inputs(old.cfg, seed=7)
    torch.testing.assert_close(predict_ig(wide, with_stem.numpy(), visited.numpy(), CPU),
                               predict_ig(old, xyz.numpy(), visited.numpy(), CPU),
                               rtol=0, atol=1e-6)


def test_a_channel_network_trains_resumes_and_is_evaluated_with_its_segmenter(tiny_run,
                                                                             tmp_path):
    run = tmp_path / "run"
    train = ("train", "--preset", "tiny", "--plants", "toy", "--init",
             tiny_run / "checkpoint.pt", "--input-organs", "stem", "--label-noise", "0.2",
             "--out", run)
    code, out = invoke(*train, "--iterations", "6")
    assert code == 0, out
    code, out = invoke(*train, "--iterations", "12", "--resume")  # 4-channel replay buffer
    assert code == 0, out
    ckpt = load_checkpoint(run / "checkpoint.pt")
    meta = checkpoint_meta(ckpt)
    assert meta.input_organs == ("stem",) and ckpt["iteration"] == 12
    assert meta.segmentation == {"segmenter": "simulated", "label_noise": 0.2,
                                 "miss_rate": 0.0}
    assert ckpt["buffer"]["points"].shape[-1] == 4 and ckpt["buffer"]["point_dims"] == 4
    net = network_from_checkpoint(ckpt, CPU)
    assert net.features.stem.weight[:, 3].abs().sum() > 0  # the channel was trained
    assert segmentation_of(EvalConfig(), meta) == Segmentation(label_noise=0.2)
    asked = EvalConfig(segmentation=Segmentation(label_noise=0.5))  # a robustness check
    assert segmentation_of(asked, meta) == Segmentation(label_noise=0.5)
    xyz_meta = checkpoint_meta(tiny_run / "checkpoint.pt")
    assert segmentation_of(EvalConfig(), xyz_meta) == Segmentation()  # as before
    code, out = invoke("evaluate", "--planner", f"sslnbv@{run / 'checkpoint.pt'}", "--plants",
                       "toy", "--reps", "2", "--workers", "1", "--allow-seen-plants",
                       "--json", "--out", tmp_path / "eval")
    assert code == 0, out
    summary = json.loads((tmp_path / "eval" / "summary.json").read_text())
    assert (summary["segmenter"], summary["label_noise"]) == ("simulated", 0.2)


def test_mismatched_channels_give_one_clear_line(tiny_run, tmp_path):
    run = tmp_path / "run"
    code, out = invoke("train", "--preset", "tiny", "--plants", "toy", "--iterations", "2",
                       "--input-organs", "stem", "--out", run)
    assert code == 0, out
    code, out = invoke("train", "--preset", "tiny", "--plants", "toy", "--iterations", "2",
                       "--init", run / "checkpoint.pt", "--input-organs", "leaf",
                       "--out", tmp_path / "again")
    assert_one_line_error(code, out, "--input-organs leaf cannot apply when fine-tuning",
                          "its network reads stem", "leave --input-organs out")
    plugin = tmp_path / "blind.py"
    plugin.write_text("def make(scenario):\n    return Blind()\n\n\nclass Blind:\n"
                      "    def segment(self, capture):\n        return None\n")
    code, out = invoke("evaluate", "--planner", f"sslnbv@{run / 'checkpoint.pt'}", "--plants",
                       "toy", "--reps", "1", "--workers", "1", "--allow-seen-plants",
                       "--segmenter", f"{plugin}:make", "--out", tmp_path / "eval")
    assert_one_line_error(code, out, "the network's input_organs stem: segmenter",
                          "blind.py:make cannot label the captures of toy", "plug in a model")
