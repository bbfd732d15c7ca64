"""IG labels (the plug-in point of a new IG metric): exact values on hand-made clouds, the
cycle against brute force, and a trained network's label following its checkpoint."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sslnbv.geometry.metrics import (
    LABELS,
    ViewNovelty,
    count_scale,
    get_label,
    intersection_mask,
    register_label,
)
from sslnbv.learning.checkpoint import checkpoint_label
from sslnbv.learning.config import ssl_config
from sslnbv.learning.online import train_sslnbv
from test_learning_fakes import FakeCycle

DELTA = 0.003


def test_each_label_on_a_hand_made_cloud():
    cloud = np.c_[0.01 * np.arange(8), np.zeros(8), np.zeros(8)]
    new = np.array([True] * 2 + [False] * 6)  # 2 of 8 points new, 10 points in P^a
    v = ViewNovelty(cloud, new, n_accumulated=10, count_scale=100.0)
    assert LABELS["share"](v) == pytest.approx(2 / 8)
    assert LABELS["count"](v) == pytest.approx(2 / 100)
    assert LABELS["log_count"](v) == pytest.approx(math.log(3) / math.log(101))
    assert LABELS["growth"](v) == pytest.approx(2 / 12)


def test_labels_of_an_empty_view_and_of_the_first_view():
    empty = ViewNovelty(np.zeros((0, 3)), np.zeros(0, bool), 0, 100.0)
    assert all(fn(empty) == 0.0 for fn in LABELS.values())
    first = ViewNovelty(np.ones((5, 3)), np.ones(5, bool), 0, 100.0)
    assert LABELS["share"](first) == LABELS["growth"](first) == 1.0


def test_count_scale_follows_the_resolution():
    assert count_scale(0.003) == pytest.approx(0.35 / 0.003**2)
    assert count_scale(0.01) == pytest.approx(3500.0)
    with pytest.raises(ValueError, match="positive"):
        count_scale(0.0)


def test_unknown_label_names_the_choices():
    with pytest.raises(ValueError, match="share, count"):
        get_label("nope")


@pytest.mark.parametrize("label", sorted(LABELS))
def test_the_cycle_measures_its_label_as_brute_force_does(make_cycle, label):
    cycle = make_cycle(3)
    cycle.label, cycle._label_fn = label, LABELS[label]  # the same cycle, another label
    state = cycle.reset(0)
    for view in (11, 22, 5):
        acc = state.accumulated.copy()
        expect_candidate = cycle.candidate_label(view)
        cloud = cycle.capture(view)
        new = ~intersection_mask(cloud, acc, cycle.delta_m)
        brute = LABELS[label](ViewNovelty(cloud, new, len(acc), count_scale(cycle.delta_m)))
        state = cycle.step(view)
        assert state.label[-1] == pytest.approx(brute) == pytest.approx(expect_candidate)


def test_count_labels_rank_the_views_alike(make_cycle):
    """count, log_count and growth are monotone in |P^n| at a given step: one ceiling."""
    cycle = make_cycle(1)
    cycle.reset(4)
    views = range(1, cycle.n_candidates)
    ranks = []
    for label in ("count", "log_count", "growth"):
        cycle._label_fn = LABELS[label]
        ranks.append(np.argsort([cycle.candidate_label(v) for v in views], kind="stable"))
    assert all(np.array_equal(ranks[0], r) for r in ranks[1:])


def test_a_label_registered_from_outside_trains(tmp_path):
    @register_label("test_double_count")
    def double_count(v: ViewNovelty) -> float:
        return 2.0 * v.n_new / v.count_scale

    try:
        cfg = ssl_config("tiny", iterations=6, label="test_double_count")
        path = train_sslnbv(cfg, lambda rng: FakeCycle(rng, "test_double_count"), tmp_path, 0)
        assert checkpoint_label(path) == "test_double_count"
    finally:
        del LABELS["test_double_count"]


def test_trainer_refuses_cycles_of_another_label(tmp_path):
    with pytest.raises(ValueError, match="'count' label"):
        train_sslnbv(ssl_config("tiny", iterations=2, label="share"),
                     lambda rng: FakeCycle(rng, "count"), tmp_path, 0)


@pytest.mark.slow  # trains, evaluates on S1, fine-tunes
def test_a_checkpoints_label_is_used_by_its_planner_and_its_fine_tuning(tmp_path, toy_objs):
    import csv

    from test_cli import invoke, json_of

    run, tuned = tmp_path / "run", tmp_path / "tuned"
    code, out = invoke("train", "--preset", "tiny", "--plants", toy_objs[1], "--label",
                       "count", "--out", run, "--json")
    assert code == 0, out
    assert json_of(out)["label"] == "count"
    code, out = invoke("evaluate", "--planner", "sslnbv", "--checkpoint", run / "checkpoint.pt",
                       "--plants", toy_objs[0], "--reps", "2", "--out", tmp_path / "e", "--json")
    assert code == 0, out
    assert json_of(out)["ig_label"] == "count"
    with open(tmp_path / "e" / "runs.csv") as fh:
        rows = list(csv.DictReader(fh))
    counts = [float(r["label"]) for r in rows if r["step"] != "1"]
    shares = [float(r["ig"]) for r in rows if r["step"] != "1"]
    assert max(counts) < 0.5 and counts != pytest.approx(shares)  # units of |P^n|, not Eq. 2
    code, out = invoke("train", "--preset", "tiny", "--plants", toy_objs[1], "--init",
                       run / "checkpoint.pt", "--out", tuned, "--json")
    assert code == 0, out
    assert json_of(out)["label"] == "count"


def test_earlier_labels_are_the_label_against_each_earlier_cloud(make_cycle):
    """Hindsight labels: the capture at a view against P^a after 1, 2, ... earlier views."""
    views = (0, 11, 22, 5, 17)
    cycle = make_cycle(3)
    cycle.label, cycle._label_fn = "count", LABELS["count"]
    state = cycle.reset(views[0])
    clouds = [state.accumulated.copy()]
    for view in views[1:]:
        state = cycle.step(view)
        clouds.append(state.accumulated.copy())
    scale = count_scale(cycle.delta_m)
    for position, view in enumerate(views):
        got = cycle.earlier_labels(view)
        cloud = cycle.capture(view)
        brute = [LABELS["count"](ViewNovelty(
            cloud, ~intersection_mask(cloud, acc, cycle.delta_m), len(acc), scale))
            for acc in clouds[:position]]
        assert got == pytest.approx(brute)
        if position:
            assert got[-1] == pytest.approx(state.label[position])
    assert max(cycle.earlier_labels(views[-1])) > 0
    with pytest.raises(ValueError):
        cycle.earlier_labels(30)  # not visited
