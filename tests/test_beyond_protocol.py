"""Beyond the paper's protocol (its section 4.2): movement cost, stopping, organ-level
coverage and larger candidate sets, each checked on hand-made cases."""

from __future__ import annotations

import csv
from types import SimpleNamespace

import numpy as np
import pytest

from sslnbv.env.cycle import ReconstructionCycle
from sslnbv.evaluation.harness import Episode, StopRule, run_episode
from sslnbv.evaluation.stats import pad_curves
from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.geometry.metrics import ViewNovelty, count, share
from sslnbv.geometry.path import path_lengths_m
from sslnbv.geometry.pose import Pose, look_at
from sslnbv.planners.base import Planner, make_planner, movement_utility, unvisited
from sslnbv.world.ground_truth import ground_truth_cloud, ground_truth_organs
from sslnbv.world.mesh import ORGANS, PlantMesh
from sslnbv.world.scenarios import get_scenario
from test_cli import invoke, json_of

FRUIT, LEAF = ORGANS.index("fruit"), ORGANS.index("leaf")


def _view(angle_deg: float, height_m: float, radius_m: float = 0.6,
          axis=(0.0, 0.0), pitch_deg: float = 0.0) -> Pose:
    a = np.radians(angle_deg)
    eye = np.array([axis[0] + radius_m * np.cos(a), axis[1] + radius_m * np.sin(a), height_m])
    rise = radius_m * np.tan(np.radians(pitch_deg))
    return look_at(eye, np.array([axis[0], axis[1], height_m + rise]))


# -- movement cost --------------------------------------------------------------------------
def test_path_length_is_the_arc_plus_the_height_change():
    poses = [_view(0, 0.04), _view(90, 0.25), _view(350, 0.04), _view(0, 0.04, pitch_deg=20)]
    d = path_lengths_m(poses)
    assert d[0, 1] == pytest.approx(0.6 * np.pi / 2 + 0.21)
    assert d[0, 2] == pytest.approx(0.6 * np.radians(10))  # the shorter way round
    assert d[1, 2] == pytest.approx(0.6 * np.radians(100) + 0.21)
    assert d[0, 3] == pytest.approx(0.0, abs=1e-12)  # tilting in place costs nothing
    np.testing.assert_allclose(d, d.T)
    # about another axis (RW's semi-cylinder: radius 0.45 about (0.9, 0))
    rw = [_view(180, 0.75, 0.45, (0.9, 0.0)), _view(240, 1.25, 0.45, (0.9, 0.0))]
    assert path_lengths_m(rw, (0.9, 0.0))[0, 1] == pytest.approx(0.45 * np.pi / 3 + 0.5)


def test_s1_neighbours_are_one_eleventh_of_the_circle_apart(make_cycle):
    d = make_cycle(0).path_lengths_m
    assert d[0, 3] == pytest.approx(0.6 * 2 * np.pi / 11)  # a1h1 -> a2h1
    assert d[0, 1] == pytest.approx(0.21)  # a1h1 -> a1h2
    assert d[0, 30] == pytest.approx(0.6 * 2 * np.pi / 11)  # a1h1 -> a11h1, across 0 deg


def test_movement_utility_trades_gain_against_travel():
    gains = np.array([9.0, 10.0, 8.0, 99.0])
    visited = np.array([False, False, False, True])
    travel = np.array([0.2, 1.0, 0.0, 0.0])
    assert np.argmax(movement_utility(gains, visited, travel, 0.0)) == 1  # the paper's
    u = movement_utility(gains, visited, travel, 0.5)
    np.testing.assert_allclose(u[:3], [0.9 - 0.1, 1.0 - 0.5, 0.8])  # gains over the best
    assert u[3] == -np.inf and np.argmax(u) == 0
    assert np.argmax(movement_utility(gains, visited, travel, 10.0)) == 2


def test_a_high_move_cost_makes_the_oracle_go_to_the_nearest_view(make_cycle):
    planner = make_planner("ig-oracle", move_cost_per_m=100.0)
    cycle = make_cycle(3)
    planner.reset(cycle, np.random.default_rng(0))
    state = cycle.reset(4)
    while not cycle.done:
        here = state.history[-1]
        view = planner.select(state)
        free = unvisited(state)
        assert cycle.path_lengths_m[here, view] == pytest.approx(
            cycle.path_lengths_m[here, free].min())
        state = cycle.step(view)
    hops = [cycle.path_lengths_m[a, b] for a, b in zip(state.history[:-1], state.history[1:],
                                                       strict=True)]
    np.testing.assert_allclose(state.distance_m, np.cumsum([0.0, *hops]))


def test_without_move_cost_the_choice_is_the_papers(make_cycle):
    planner = make_planner("ig-oracle")
    cycle = make_cycle(1)
    planner.reset(cycle, np.random.default_rng(0))
    state = cycle.reset(0)
    view = planner.select(state)
    free = unvisited(state)
    assert view == free[np.argmax([cycle.candidate_label(int(v)) for v in free])]
    with pytest.raises(ValueError, match=">= 0"):
        make_planner("random", move_cost_per_m=-1.0)


# -- stopping ---------------------------------------------------------------------------------
class RiseThenHalve(Planner):
    """Scores the next view in index order at 1, 2, then 1, 1/2, 1/4, ... (a peak of 2)."""

    def select(self, state) -> int:
        gains = np.zeros(len(state.visited))
        gains[unvisited(state)[0]] = 2.0 ** min(state.step - 1, 3 - state.step)
        return self.choose(state, gains)


def _episode(start: int = 0) -> Episode:
    return Episode(1, 0, "toy", get_scenario("s1").sample_placement(np.random.default_rng(0)),
                   start, 7)


@pytest.fixture
def toy_factory(toy, small_s1):
    from sslnbv.env.factory import CycleFactory

    factory = CycleFactory(small_s1, ("toy",))
    factory._meshes["toy"] = toy
    return factory


def test_the_gain_rule_stops_when_the_best_gain_falls_under_its_share_of_the_peak(
        toy_factory):
    # decisions score 1, 2, 1, 1/2, 1/4: under 0.2 of the peak (2) at the fifth decision
    record = run_episode(toy_factory, _episode(), RiseThenHalve(), StopRule(gain_ratio=0.2))
    assert record.views == [0, 1, 2, 3, 4] and record.best_gain == [1.0, 2.0, 1.0, 0.5]
    assert record.n_views == 10 and len(record.plan_time_s) == 4
    full = run_episode(toy_factory, _episode(), RiseThenHalve(), StopRule())
    assert len(full.views) == 10 and full.recon_ratio[:5] == record.recon_ratio


def test_the_distance_budget_is_never_exceeded(toy_factory):
    record = run_episode(toy_factory, _episode(), make_planner("random"),
                         StopRule(distance_budget_m=2.0))
    assert record.distance_m[-1] <= 2.0 < 10
    assert 1 < len(record.views) < 10


def test_a_planner_without_scores_ignores_the_gain_rule(toy_factory):
    record = run_episode(toy_factory, _episode(), make_planner("random"),
                         StopRule(gain_ratio=0.99))
    assert len(record.views) == 10
    with pytest.raises(ValueError, match=">= 0"):
        StopRule(distance_budget_m=-1.0)


def test_stopped_cycles_are_held_at_their_last_value():
    np.testing.assert_array_equal(pad_curves([[0.2, 0.5], [0.1, 0.4, 0.6]], 4),
                                  [[0.2, 0.5, 0.5, 0.5], [0.1, 0.4, 0.6, 0.6]])


# -- organ-level coverage ----------------------------------------------------------------------
class TwoOrganSource:
    """A hand-made plant: 10 fruit points (x = 0..9 mm) and 30 leaf points (x = 20..49 mm);
    view 0 sees the leaf and the first half of the fruit, view 1 the other half."""

    delta_m = 1e-4
    workspace_bounds_m = None
    grid_shape = None
    camera = CameraIntrinsics(width_px=16, height_px=12)

    def __init__(self) -> None:
        x = np.r_[np.arange(10), np.arange(20, 50)] * 1e-3
        self.points = np.c_[x, np.zeros_like(x), np.zeros_like(x)]
        self.organs = np.r_[np.full(10, FRUIT), np.full(30, LEAF)]
        self.views = [np.r_[0:5, 10:40], np.r_[5:10]]
        self.candidates = (_view(0, 0.1), _view(180, 0.1))

    def capture(self, view: int) -> np.ndarray:
        return self.points[self.views[view]]

    def ground_truth(self) -> np.ndarray:
        return self.points

    def ground_truth_organs(self) -> np.ndarray:
        return self.organs


def test_organ_ratios_on_a_plant_whose_organs_are_known():
    cycle = ReconstructionCycle(TwoOrganSource(), 2)
    state = cycle.reset(0)
    assert state.organ_recon_ratio == {"leaf": [1.0], "fruit": [0.5]}
    np.testing.assert_array_equal(state.observations[0].organ, [FRUIT] * 5 + [LEAF] * 30)
    state = cycle.step(1)
    assert state.organ_recon_ratio == {"leaf": [1.0, 1.0], "fruit": [0.5, 1.0]}
    assert state.recon_ratio == [35 / 40, 1.0]
    assert state.distance_m == pytest.approx([0.0, 0.6 * np.pi])


def test_organ_weights_weight_the_label_not_eq2():
    plain = ReconstructionCycle(TwoOrganSource(), 2, "count")
    weighted = ReconstructionCycle(TwoOrganSource(), 2, "count", {"fruit": 5.0})
    for cycle in (plain, weighted):
        cycle.reset(0)
    assert weighted.candidate_label(1) == pytest.approx(5 * plain.candidate_label(1))
    assert weighted.step(1).ig == plain.step(1).ig == [1.0, 1.0]  # Eq. 2 stays unweighted
    with pytest.raises(ValueError, match="unknown organ"):
        ReconstructionCycle(TwoOrganSource(), 2, organ_weights={"root": 2.0})


def test_weighted_share_and_count_by_hand():
    v = ViewNovelty(np.zeros((4, 3)), np.array([True, True, False, False]), 0, 10.0,
                    np.array([3.0, 1.0, 1.0, 1.0]))
    assert share(v) == pytest.approx(4 / 6) and count(v) == pytest.approx(0.4)


def test_ground_truth_points_take_the_organ_of_their_triangle():
    fruit = np.array([[0, 0, 0.1], [0.02, 0, 0.1], [0, 0.02, 0.1]])
    leaf = fruit + [0.1, 0, 0.1]
    mesh = PlantMesh("two", np.vstack([fruit, leaf]), np.array([[0, 1, 2], [3, 4, 5]]),
                     np.array([FRUIT, LEAF]))
    gt = ground_truth_cloud(mesh)
    organs = ground_truth_organs(mesh, gt)
    np.testing.assert_array_equal(organs, np.where(gt[:, 2] < 0.15, FRUIT, LEAF))
    assert set(organs) == {FRUIT, LEAF}


# -- larger candidate sets -------------------------------------------------------------------
def test_finer_scenarios_have_99_and_297_views_some_tilted():
    s1, s99, s297 = (get_scenario(n) for n in ("s1", "s1-99", "S1-297"))
    assert (s99.n_candidates, s99.grid_shape) == (99, (33, 3))
    assert (s297.n_candidates, s297.grid_shape) == (297, (33, 9))
    tilt = [np.degrees(np.arcsin(p.forward[2])) for p in s99.candidates()[:3]]
    np.testing.assert_allclose(tilt, [20.0, 0.0, -20.0], atol=1e-9)  # up, level, down
    assert all(abs(p.forward[2]) < 1e-12 for p in s1.candidates())  # the paper's stay level


def test_a_network_for_99_views_trains_and_plans(tmp_path):
    import torch

    from sslnbv.learning.config import ssl_config
    from sslnbv.learning.online import train_sslnbv
    from test_learning_fakes import FakeCycle

    run = train_sslnbv(ssl_config("tiny", iterations=4),
                       lambda rng: FakeCycle(rng, n_candidates=99), tmp_path / "run", 0)
    planner = make_planner("sslnbv", checkpoint=run, device=torch.device("cpu"),
                           move_cost_per_m=0.5)
    assert planner.net.n_candidates == 99
    cycle = FakeCycle(np.random.default_rng(1), n_candidates=99)
    planner.reset(cycle, np.random.default_rng(0))
    state = cycle.reset(0)
    view = planner.select(state)
    assert 0 < view < 99 and planner.last_gains.shape == (99,)
    with pytest.raises(ValueError, match="predicts 99 views"):
        planner.reset(FakeCycle(np.random.default_rng(2), n_candidates=33),
                      np.random.default_rng(0))


# -- the command line --------------------------------------------------------------------------
@pytest.mark.slow  # two evaluations of S1 with the oracle, then plots and tables of them
def test_evaluate_with_move_cost_stopping_and_organ_weights(tmp_path):
    args = ("--plants", "toy", "--reps", "2", "--workers", "1")
    code, out = invoke("evaluate", "--planner", "ig-oracle", *args, "--out", tmp_path / "a",
                       "--move-cost", "0.5", "--stop-gain-ratio", "0.3",
                       "--organ-weights", "leaf=2", "--json")
    assert code == 0, out
    s = json_of(out)
    assert s["move_cost_per_m"] == 0.5 and s["organ_weights"] == {"leaf": 2.0}
    assert 1 <= s["views_used_mean"] <= 10 and len(s["recon_ratio_mean"]) == 10
    assert s["distance_m_mean"] == s["distance_m_mean_per_view"][-1] > 0
    assert set(s["organ_final_recon_ratio"]) == {"leaf", "stem"}
    with open(tmp_path / "a" / "runs.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert rows[0]["distance_m"] == "0.000000" and rows[0]["recon_ratio_fruit"] == ""
    assert rows[0]["best_gain"] == "" and float(rows[1]["best_gain"]) > 0
    assert (tmp_path / "a" / "recon_distance.png").is_file()
    code, out = invoke("evaluate", "--planner", "random", *args, "--out", tmp_path / "b",
                       "--distance-budget", "1.5")
    assert code == 0, out
    code, out = invoke("plot", tmp_path / "a", tmp_path / "b", "--distance",
                       "--out", tmp_path / "d.png")
    assert code == 0 and (tmp_path / "d.png").is_file(), out
    code, out = invoke("compare", tmp_path / "a", tmp_path / "b", "--out", tmp_path / "t.md")
    assert code == 0, out
    assert "views used, distance (m)" in (tmp_path / "t.md").read_text()
    code, out = invoke("compare", tmp_path / "a", tmp_path / "b", "--column",
                       "recon_ratio_leaf", "--out", tmp_path / "leaf.md")
    assert code == 0 and "recon_ratio_leaf after" in (tmp_path / "leaf.md").read_text(), out
    code, out = invoke("plot", tmp_path / "a", tmp_path / "b", "--column",
                       "recon_ratio_leaf", "--out", tmp_path / "leaf.png")
    assert code == 0 and (tmp_path / "leaf.png").is_file(), out
    code, out = invoke("plot", tmp_path / "a", tmp_path / "b", "--column",
                       "recon_ratio_fruit", "--out", tmp_path / "fruit.png")
    assert code == 2 and "no cycle has values" in out and not (tmp_path / "fruit.png").exists()
    code, out = invoke("compare", tmp_path / "a", tmp_path / "b", "--column",
                       "recon_ratio_fruit")
    assert code == 2 and "no cycle has values" in out, out


@pytest.mark.parametrize("option, message", [
    (("--organ-weights", "fruit"), "ORGAN=WEIGHT"),
    (("--organ-weights", "root=2"), "unknown organ"),
    (("--move-cost", "-1"), "--move-cost must be at least 0"),
    (("--stop-gain-ratio", "-0.1"), "--stop-gain-ratio must be in [0.0, 1.0]"),
])
def test_bad_beyond_protocol_options_give_one_clear_error(option, message, tmp_path):
    code, out = invoke("evaluate", "--planner", "random", "--plants", "toy", "--reps", "1",
                       "--out", tmp_path / "x", *option)
    assert code == 2 and message in out, out


def test_choose_needs_no_cycle_travel_without_a_move_cost():
    """A planner used outside a cycle (a test's namespace) still chooses by its gains."""
    planner = make_planner("random")
    planner.cycle = SimpleNamespace()
    state = SimpleNamespace(visited=np.array([True, False, False]), history=[0])
    assert planner.choose(state, np.array([5.0, 1.0, 2.0])) == 2


@pytest.mark.slow  # trains on S1-99 and evaluates it
def test_train_and_evaluate_a_99_view_network_from_the_command_line(tmp_path):
    code, out = invoke("train", "--scenario", "s1-99", "--preset", "tiny", "--plants", "toy",
                       "--iterations", "2", "--out", tmp_path / "run", "--json")
    assert code == 0, out
    code, out = invoke("evaluate", "--scenario", "s1-99", "--planner", "sslnbv",
                       "--checkpoint", tmp_path / "run" / "checkpoint.pt", "--plants", "toy",
                       "--reps", "1", "--allow-seen-plants", "--move-cost", "1",
                       "--out", tmp_path / "e", "--json")
    assert code == 0, out
    with open(tmp_path / "e" / "runs.csv") as fh:
        views = [int(r["view"]) for r in csv.DictReader(fh)]
    assert len(set(views)) == 10 and max(views) < 99
