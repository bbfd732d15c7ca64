"""Epsilon-greedy view selection, step 2 of section 2.1.1 (Eq. 1)."""

from __future__ import annotations

import numpy as np


def epsilon_schedule(t: int, eps_ini: float, eps_min: float, rho: float) -> float:
    """epsilon_t = max(eps_min, rho^(t-1) * eps_ini), t = 1, 2, ... (Eq. 1, step 2)."""
    if t < 1:
        raise ValueError(f"t counts from 1, got {t}")
    return max(eps_min, rho ** (t - 1) * eps_ini)


def epsilon_greedy(predicted_ig: np.ndarray, visited_mask: np.ndarray, epsilon: float,
                   rng: np.random.Generator) -> int:
    """Next view by Eq. 1: argmax predicted IG if epsilon < x ~ U(0, 1), else random.

    Both choices are restricted to unvisited candidates (a revisit adds nothing and
    V_t would not change).

    Parameters
    ----------
    predicted_ig : (M,) float
        G_hat_t.
    visited_mask : (M,) bool
        V_t.
    epsilon : float
        epsilon_t.
    rng : numpy Generator
        Draws x and the random view.

    Returns
    -------
    int
        Index of the chosen candidate.
    """
    free = np.flatnonzero(~np.asarray(visited_mask, dtype=bool))
    if len(free) == 0:
        raise ValueError("every candidate view has been visited")
    x = rng.uniform(0.0, 1.0)
    if epsilon < x:
        return argmax_unvisited(predicted_ig, visited_mask)
    return int(rng.choice(free))


def argmax_unvisited(predicted_ig: np.ndarray, visited_mask: np.ndarray) -> int:
    """The unvisited candidate of highest predicted IG (the greedy planner's choice).

    predicted_ig : (M,) float, visited_mask : (M,) bool -> view index.
    """
    free = np.flatnonzero(~np.asarray(visited_mask, dtype=bool))
    if len(free) == 0:
        raise ValueError("every candidate view has been visited")
    return int(free[np.argmax(np.asarray(predicted_ig)[free])])
