"""Organ-targeted planning (issue #35): the segmenter plug-in and its label contract, the
simulated segmenter's error model, the roi label of SSL-Semantic-NBV from the segmenter's
labels only, and train / evaluate / compare with a target organ."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from conftest import assert_one_line_error, invoke
from sslnbv.env.cycle import ReconstructionCycle
from sslnbv.geometry.metrics import ViewNovelty, count, roi, roi_scaled
from sslnbv.learning.checkpoint import load_checkpoint
from sslnbv.world.mesh import ORGANS
from sslnbv.world.robot import DriverError
from sslnbv.world.segmenter import UNKNOWN, Capture, SimulatedSegmenter, segment_capture
from test_beyond_protocol import TwoOrganSource

FRUIT, LEAF, STEM = (ORGANS.index(o) for o in ("fruit", "leaf", "stem"))


class Constant:
    """A segmenter that labels every point ``organ``."""

    def __init__(self, organ: int) -> None:
        self.organ = organ

    def segment(self, capture: Capture) -> np.ndarray:
        return np.full(len(capture.points), self.organ)


# -- the labels, by hand ---------------------------------------------------------------------
def test_roi_label_by_hand():
    new = np.array([True, True, True, False, True, False])
    mine = np.array([True, False, True, True, False, False])  # 2 of them new
    v = ViewNovelty(np.zeros((6, 3)), new, 0, 10.0, roi=mine)
    assert roi(v) == pytest.approx(math.log(3) + math.log(5) / 10)
    weighted = ViewNovelty(np.zeros((6, 3)), new, 0, 10.0, np.array([5.0, 1, 1, 1, 1, 1]), mine)
    assert roi(weighted) == pytest.approx(math.log(1 + 6) + math.log(1 + 8) / 10)
    unlabelled = ViewNovelty(np.zeros((6, 3)), new, 0, 10.0)  # no point known the target
    assert roi(unlabelled) == pytest.approx(math.log(5) / 10)
    # the scaled label: the same ranking, log_count's scale (count_scale 10.0 here)
    assert roi_scaled(v) == pytest.approx(roi(v) / math.log(11.0))


def test_roi_reads_the_segmenters_labels_not_the_ground_truth():
    """View 0 sees 5 fruit and 30 leaf points, all new; view 1 the 5 other fruit points."""
    truth = ReconstructionCycle(TwoOrganSource(), 2, "roi", target="fruit")
    assert truth.reset(0).label == [pytest.approx(math.log(6) + math.log(36) / 10)]
    assert truth.candidate_label(1) == pytest.approx(math.log(6) + math.log(6) / 10)
    blind = ReconstructionCycle(TwoOrganSource(), 2, "roi", target="fruit",
                                segmenter=Constant(UNKNOWN))
    assert blind.reset(0).label == [pytest.approx(math.log(36) / 10)]
    assert blind.state.ig == truth.state.ig == [1.0]  # Eq. 2 knows no organs
    assert blind.state.organ_recon_ratio == truth.state.organ_recon_ratio  # R: ground truth


def test_organ_weighted_count_reads_the_segmenters_labels():
    scale = ReconstructionCycle(TwoOrganSource(), 2)._count_scale
    perfect = ReconstructionCycle(TwoOrganSource(), 2, "count", {"fruit": 5.0})
    all_fruit = ReconstructionCycle(TwoOrganSource(), 2, "count", {"fruit": 5.0},
                                    segmenter=Constant(FRUIT))
    unknown = ReconstructionCycle(TwoOrganSource(), 2, "count", {"fruit": 5.0},
                                  segmenter=Constant(UNKNOWN))
    assert perfect.reset(0).label == [pytest.approx((5 * 5 + 30) / scale)]
    assert all_fruit.reset(0).label == [pytest.approx(5 * 35 / scale)]
    assert unknown.reset(0).label == [pytest.approx(35 / scale)]  # unknown counts 1
    v = ViewNovelty(np.zeros((2, 3)), np.array([True, True]), 0, scale)
    assert count(v) == pytest.approx(2 / scale)


def test_a_target_label_needs_a_target_and_an_organ():
    with pytest.raises(ValueError, match="label roi counts the new points of a target"):
        ReconstructionCycle(TwoOrganSource(), 2, "roi")
    with pytest.raises(ValueError, match="is no organ"):
        ReconstructionCycle(TwoOrganSource(), 2, "roi", target="root")


# -- the simulated segmenter's error model ---------------------------------------------------
def _capture(truth: np.ndarray, seed: int) -> Capture:
    return Capture(np.zeros((len(truth), 3)), None, truth, np.random.default_rng(seed))


def test_the_simulated_segmenter_hits_its_error_rates():
    truth = np.r_[np.full(20_000, FRUIT), np.full(20_000, LEAF)]
    seg = SimulatedSegmenter(label_noise=0.1, miss_rate=0.3, target=FRUIT)
    labels = seg.segment(_capture(truth, 7))
    missed = labels == UNKNOWN
    assert not missed[truth == LEAF].any()  # only the target is missed
    assert missed[truth == FRUIT].mean() == pytest.approx(0.3, abs=0.015)
    swapped = (labels != truth) & ~missed
    assert swapped[~missed].mean() == pytest.approx(0.1, abs=0.008)
    other = labels[swapped]
    assert ((other >= 0) & (other < len(ORGANS))).all()
    counts = np.bincount(other, minlength=len(ORGANS))  # the others, uniformly
    leafs_to = counts[[k for k in range(len(ORGANS)) if k not in (FRUIT, LEAF)]]
    assert leafs_to.std() / leafs_to.mean() < 0.15
    np.testing.assert_array_equal(seg.segment(_capture(truth, 7)), labels)  # seeded
    assert (seg.segment(_capture(truth, 8)) != labels).any()


def test_the_perfect_segmenter_returns_the_truth_and_none_without_one():
    truth = np.array([FRUIT, LEAF, STEM])
    np.testing.assert_array_equal(SimulatedSegmenter().segment(_capture(truth, 0)), truth)
    no_truth = Capture(np.zeros((3, 3)), None, None, np.random.default_rng(0))
    assert SimulatedSegmenter().segment(no_truth) is None


@pytest.mark.parametrize("labels, needle", [
    (np.zeros(2, dtype=int), "of shape (2,) for 3 points"),
    (np.zeros(3), "float64 labels"),
    (np.array([0, 1, len(ORGANS)]), "or -1 (unknown)"),
])
def test_output_that_breaks_the_label_contract_is_the_plugins_error(labels, needle):
    class Bad:
        def segment(self, capture: Capture) -> np.ndarray:
            return labels

    with pytest.raises(DriverError, match="segmenter plug-in Bad failed in segment") as err:
        segment_capture(Bad(), _capture(np.zeros(3, dtype=int), 0))
    assert needle in str(err.value)


# -- the command line -----------------------------------------------------------------------
PLUGIN = '''import numpy as np


class Stems:
    """Labels every point a stem: whatever it sees is the target."""

    def segment(self, capture):
        return np.full(len(capture.points), {organ})


def make(scenario):
    return Stems()
'''


def test_train_online_from_a_segmenter_loaded_from_a_file(tmp_path):
    plugin = tmp_path / "stems.py"
    plugin.write_text(PLUGIN.format(organ=STEM))
    code, out = invoke("train", "--preset", "tiny", "--plants", "toy", "--iterations", "4",
                       "--label", "roi", "--target", "stem", "--segmenter",
                       f"{plugin}:make", "--out", tmp_path / "run")
    assert code == 0, out
    ckpt = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert (ckpt["train_config"]["label"], ckpt["train_config"]["target"]) == ("roi", "stem")
    assert ckpt["provenance"]["segmentation"]["segmenter"] == f"{plugin}:make"
    with open(tmp_path / "run" / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4
    for row in rows:  # every new point is a stem: roi = 1.1 log(1 + |P^n|), |P^n| whole
        new = math.expm1(float(row["label"]) / 1.1)
        assert new > 1 and new == pytest.approx(round(new), abs=1e-6), row


@pytest.mark.slow  # three evaluations of S1, compared
def test_evaluate_reports_the_target_organs_curve_and_compare_tests_it(tmp_path):
    args = ("--plants", "toy", "--reps", "2", "--workers", "1", "--target", "stem", "--json")
    for planner in ("random", "ig-oracle"):
        code, out = invoke("evaluate", "--planner", planner, *args, "--label", "roi",
                           "--label-noise", "0.2", "--out", tmp_path / planner)
        assert code == 0, out
    summary = json.loads((tmp_path / "random" / "summary.json").read_text())
    organ = summary["target_organ"]
    assert (summary["target"], organ["organ"], organ["cycles"]) == ("stem", "stem", 2)
    assert summary["ig_label"] == "roi" and summary["label_noise"] == 0.2
    with open(tmp_path / "random" / "runs.csv") as fh:
        rows = list(csv.DictReader(fh))
    by_step = [np.mean([float(r["recon_ratio_stem"]) for r in rows if r["step"] == str(i)])
               for i in range(1, 11)]
    np.testing.assert_allclose(organ["recon_ratio_mean"], by_step, atol=1e-6)
    assert organ["auc"] == pytest.approx(np.mean(by_step), abs=1e-5)
    assert organ["views_to_0.8"] == next(i + 1 for i, r in enumerate(by_step) if r >= 0.8)
    assert summary["auc"] != organ["auc"]  # the whole plant's stays beside it
    code, out = invoke("compare", tmp_path / "random", tmp_path / "ig-oracle",
                       "--out", tmp_path / "t.md")
    assert code == 0, out
    table = (tmp_path / "t.md").read_text()
    assert "stem: views to 0.8 / 0.9, AUC" in table and "stem AUC, p" in table
    assert table.count("(2 cycles)") == 2


@pytest.mark.parametrize("options, needles", [
    (("--label", "roi"), ("--label roi counts the new points of a target organ",)),
    (("--target", "fruit"), ("--target fruit: none of the plants toy carries it",
                             "leaf, stem")),
    (("--target", "root"), ("--target must be one of",)),
    (("--target", "stem", "--segmenter", "no_such_module:make"), ("segmenter: cannot import",)),
    (("--segmenter", "x.py:make", "--miss-rate", "0.5"), ("--label-noise and --miss-rate",)),
])
def test_bad_semantic_options_give_one_clear_line(options, needles, tmp_path):
    code, out = invoke("evaluate", "--planner", "random", "--plants", "toy", "--reps", "1",
                       "--out", tmp_path / "x", *options)
    assert_one_line_error(code, out, *needles)
