"""Eq. 1: the epsilon schedule and epsilon-greedy choice."""

from __future__ import annotations

import numpy as np
import pytest

from sslnbv.learning.exploration import argmax_unvisited, epsilon_greedy, epsilon_schedule


def test_schedule_is_eq1():
    assert epsilon_schedule(1, 1.0, 0.2, 0.95) == 1.0
    assert epsilon_schedule(2, 1.0, 0.2, 0.95) == pytest.approx(0.95)
    assert epsilon_schedule(11, 1.0, 0.2, 0.95) == pytest.approx(0.95 ** 10)
    # 0.95^31 = 0.204 > 0.2, 0.95^32 = 0.194 -> floor from t = 33
    assert epsilon_schedule(32, 1.0, 0.2, 0.95) == pytest.approx(0.95 ** 31)
    assert epsilon_schedule(33, 1.0, 0.2, 0.95) == 0.2
    assert epsilon_schedule(10_000, 1.0, 0.2, 0.95) == 0.2
    assert epsilon_schedule(1, 0.2, 0.2, 0.95) == 0.2  # S2: constant
    with pytest.raises(ValueError):
        epsilon_schedule(0, 1.0, 0.2, 0.95)


def test_greedy_picks_the_best_unvisited():
    ig = np.array([0.9, 0.1, 0.5, 0.7])
    visited = np.array([True, False, False, False])
    rng = np.random.default_rng(0)
    assert all(epsilon_greedy(ig, visited, 0.0, rng) == 3 for _ in range(50))
    assert argmax_unvisited(ig, visited) == 3


def test_exploration_is_uniform_over_unvisited_only():
    ig = np.array([0.9, 0.1, 0.5, 0.7])
    visited = np.array([True, False, True, False])
    rng = np.random.default_rng(1)
    picks = [epsilon_greedy(ig, visited, 1.0, rng) for _ in range(400)]
    assert set(picks) == {1, 3}
    assert 150 < picks.count(1) < 250


def test_epsilon_sets_the_exploration_share():
    ig = np.arange(10.0)
    visited = np.zeros(10, bool)
    rng = np.random.default_rng(2)
    picks = np.array([epsilon_greedy(ig, visited, 0.3, rng) for _ in range(2000)])
    # greedy 70 % + random hits of the best 3 % -> 73 % at view 9
    assert abs(np.mean(picks == 9) - 0.73) < 0.04


def test_all_visited_is_an_error():
    with pytest.raises(ValueError, match="visited"):
        epsilon_greedy(np.zeros(2), np.ones(2, bool), 0.5, np.random.default_rng(0))
