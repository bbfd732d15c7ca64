"""The reconstruction cycle: IG, fusion, R and the planners' contract."""

from __future__ import annotations

import numpy as np
import pytest

from sslnbv.geometry.metrics import reconstruction_ratio
from sslnbv.planners import make_planner, planner_names
from sslnbv.planners.simple import zigzag_views


def test_cycle_records_ig_and_rising_ratio(make_cycle):
    cycle = make_cycle(0)
    state = cycle.reset(0)
    assert state.ig == [1.0] and state.step == 1
    for view in (11, 22, 5):
        state = cycle.step(view)
    assert all(0 <= g <= 1 for g in state.ig)
    assert np.all(np.diff(state.recon_ratio) >= 0)
    # the incremental R equals R recomputed from scratch
    assert state.recon_ratio[-1] == pytest.approx(
        reconstruction_ratio(cycle.ground_truth, state.accumulated, cycle.delta_m))
    assert state.visited.sum() == 4 and state.view_state.dtype == np.float32


def test_visiting_twice_is_refused(make_cycle):
    cycle = make_cycle(0)
    cycle.reset(3)
    with pytest.raises(ValueError, match="already visited"):
        cycle.step(3)
    with pytest.raises(ValueError, match="out of range"):
        cycle.step(99)


def test_failing_capture_is_an_empty_view(make_cycle):
    cycle = make_cycle(0)
    cycle.reset(0)
    real = cycle.source.capture

    def broken(view):
        if view == 7:
            raise RuntimeError("sensor timeout")
        return real(view)

    cycle.source.capture = broken
    state = cycle.step(7)
    assert state.ig[-1] == 0.0 and state.step == 2


def test_candidate_ig_equals_the_measured_ig(make_cycle):
    cycle = make_cycle(1)
    cycle.reset(0)
    predicted = cycle.candidate_ig(16)
    gain = cycle.coverage_gain(16)
    r_before = cycle.state.recon_ratio[-1]
    state = cycle.step(16)
    assert state.ig[-1] == pytest.approx(predicted)
    assert state.recon_ratio[-1] - r_before == pytest.approx(gain)


@pytest.mark.parametrize("name", ["random", "predefined", "oracle", "ig-oracle"])
def test_planners_never_repeat_a_view(make_cycle, name):
    cycle = make_cycle(2)
    planner = make_planner(name)
    planner.reset(cycle, np.random.default_rng(0))
    state = cycle.reset(5)
    while not cycle.done:
        state = cycle.step(planner.select(state))
    assert len(set(state.history)) == len(state.history) == 10


def test_zigzag_is_the_papers_pattern():
    views = zigzag_views((11, 3))
    heights = [v % 3 for v in views]
    assert heights == [0, 1, 2, 1, 0, 1, 2, 1, 0, 1, 2]
    assert [v // 3 for v in views] == list(range(11))


def test_predefined_visits_zigzag_views_in_random_order(make_cycle):
    zig = set(zigzag_views((11, 3)))
    orders = []
    for seed in range(3):
        cycle = make_cycle(seed)
        planner = make_planner("predefined")
        planner.reset(cycle, np.random.default_rng(seed))
        state = cycle.reset(0)  # a1h1, itself a zigzag view
        while not cycle.done:
            state = cycle.step(planner.select(state))
        assert set(state.history) <= zig
        orders.append(tuple(state.history))
    assert len(set(orders)) == 3


def test_oracle_is_best_at_the_next_view(make_cycle):
    gains = {}
    for name in ("oracle", "random"):
        cycle = make_cycle(3)
        planner = make_planner(name)
        planner.reset(cycle, np.random.default_rng(0))
        state = cycle.reset(0)
        state = cycle.step(planner.select(state))
        gains[name] = state.recon_ratio[1]
    assert gains["oracle"] >= gains["random"]


def test_registry_lists_and_rejects():
    assert {"random", "predefined", "oracle", "ig-oracle"} <= set(planner_names())
    with pytest.raises(ValueError, match="unknown planner"):
        make_planner("nope")


def test_gymnasium_env_api(make_cycle):
    from gymnasium.utils.env_checker import check_env

    from sslnbv.env.gym import NBVEnv

    env = NBVEnv(lambda rng: make_cycle(int(rng.integers(1000))), 33, n_points=64)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0, options={"start_view": 2})
    assert obs["points"].shape == (64, 3) and obs["view_state"][2] == 1
    _, reward, _, _, info = env.step(2)  # revisit
    assert reward == 0.0 and info["invalid_action"]
    steps, done = 1, False
    while not done:
        action = int(np.flatnonzero(obs["view_state"] == 0)[0])
        obs, reward, done, _, info = env.step(action)
        assert 0.0 <= reward <= 1.0
        steps += 1
    assert steps == 9 and info["recon_ratio"] > 0


def test_incremental_labels_equal_direct_computation(make_cycle):
    from sslnbv.geometry.metrics import information_gain, new_points

    cycle = make_cycle(4)
    state = cycle.reset(1)
    for view in (12, 30, 7):
        for v in np.flatnonzero(~state.visited):  # fill the caches before the fusion
            cycle.candidate_ig(int(v)), cycle.coverage_gain(int(v))
        state = cycle.step(view)
        for v in (0, 5, 20):  # re-check after the fusion, against brute force
            if state.visited[v]:
                continue
            cloud = cycle.capture(v)
            assert cycle.candidate_ig(v) == information_gain(cloud, state.accumulated, 0.003)
            fresh = new_points(cloud, state.accumulated, 0.003)
            covered = reconstruction_ratio(cycle.ground_truth, state.accumulated, 0.003)
            with_view = reconstruction_ratio(cycle.ground_truth,
                                             np.vstack([state.accumulated, fresh]), 0.003)
            assert cycle.coverage_gain(v) == pytest.approx(with_view - covered, abs=1e-12)


def test_predefined_starts_on_the_zigzag_at_the_episodes_angle(small_s1):
    from sslnbv.env.factory import CycleFactory
    from sslnbv.evaluation.harness import Episode, run_episode
    from sslnbv.world.scenarios import Placement

    zig, factory = zigzag_views((11, 3)), CycleFactory(small_s1, ("toy",))
    for start in (1, 14, 32):  # a1h2 and a5h3 are off the zigzag, a11h3 is on it
        episode = Episode(1, 0, "toy", Placement((0, 0, 0), 0.0), start, 7)
        record = run_episode(factory, episode, make_planner("predefined"))
        assert record.views[0] == zig[start // 3]  # same angle, the zigzag's height
        assert set(record.views) <= set(zig) and len(set(record.views)) == 10
    assert make_planner("random").start_view(14) == 14  # other planners keep the episode's
