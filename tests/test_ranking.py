"""Ranking quality of a planner's view scores against the true new points."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sslnbv.evaluation.protocol import Ranking, planner_list
from sslnbv.evaluation.ranking import ranking_markdown, ranking_quality, state_measures
from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.planners.base import PlannerSpec
from sslnbv.world.scenarios import get_scenario


def test_state_measures_of_perfect_reversed_and_flat_scores():
    truth = np.array([5.0, 1.0, 3.0, 0.0])
    assert state_measures(truth * 2, truth) == {"spearman": 1.0, "top1": 1.0, "top3": 1.0,
                                                "gain_ratio": 1.0}
    worst = state_measures(-truth, truth)
    assert worst["spearman"] == pytest.approx(-1.0)
    assert worst["top1"] == 0.0 and worst["top3"] == 0.0 and worst["gain_ratio"] == 0.0
    second = state_measures(np.array([2.0, 0.0, 3.0, 1.0]), truth)  # picks the 3-point view
    assert second["top1"] == 0.0 and second["top3"] == 1.0
    assert second["gain_ratio"] == pytest.approx(3 / 5)
    assert state_measures(np.ones(4), truth)["spearman"] == 0.0  # no ranking at all


def test_parse_planner_specs():
    assert PlannerSpec("voxel").checkpoint is None
    spec = PlannerSpec(" sslnbv@s1-fold1")
    assert spec == PlannerSpec("sslnbv", "s1-fold1") and spec.label == "sslnbv@s1-fold1"


@pytest.fixture
def toy_world(toy_objs):
    return replace(get_scenario("s1"), camera=CameraIntrinsics(160, 120),
                   plants=tuple(toy_objs), folds=((toy_objs[0],), (toy_objs[1],)))


def test_the_ig_oracle_on_the_count_label_ranks_perfectly(toy_world):
    """ig-oracle scores views by their true label, here the count of new points: rank 1.
    The coverage Oracle ranks by a different truth, nearly as well but not exactly."""
    result = ranking_quality(toy_world, Ranking(planner_list("ig-oracle,oracle"), fold=1,
                                                reps=2, steps=3))
    assert result["states"] == 6
    perfect = result["planners"]["ig-oracle"]
    assert perfect["spearman"] == pytest.approx(1.0)
    assert perfect["top1"] == perfect["gain_ratio"] == 1.0
    coverage = result["planners"]["oracle"]
    assert 0.5 < coverage["spearman"] < 1.0
    assert 0 < result["random"]["gain_ratio"] < 1
    table = "\n".join(ranking_markdown(result))
    assert "| ig-oracle | 1.000" in table and "6 states" in table


def test_a_planner_without_scores_is_refused(toy_world):
    with pytest.raises(ValueError, match="scores no views"):
        ranking_quality(toy_world, Ranking((PlannerSpec("random"),), fold=1, reps=1, steps=1))


def test_a_learned_planner_is_ranked_on_plants_it_never_saw(toy_world, tmp_path):
    from sslnbv.learning.config import TrainSpec
    from sslnbv.learning.train import train_method

    ckpt = str(train_method(TrainSpec(fold=1, preset="tiny"), toy_world,
                            tmp_path / "net")["checkpoint"])
    result = ranking_quality(toy_world, Ranking((PlannerSpec("sslnbv", ckpt),), fold=1, reps=1,
                                                steps=2))
    measures = result["planners"][f"sslnbv@{ckpt}"]
    assert -1 <= measures["spearman"] <= 1 and 0 <= measures["gain_ratio"] <= 1
    with pytest.raises(ValueError, match="was trained on"):  # fold 2 tests its training plant
        ranking_quality(toy_world, Ranking((PlannerSpec("sslnbv", ckpt),), fold=2, reps=1,
                                           steps=1))
