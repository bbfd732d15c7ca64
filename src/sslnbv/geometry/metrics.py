"""The IG metric of Eq. (2), fusion and the reconstruction ratio (sections 2.1.1, 2.3.1).

All functions take plain (n, 3) arrays; a reference cloud may also be passed as a prebuilt
:class:`scipy.spatial.cKDTree` so a loop that queries it many times builds it once.
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
from scipy.spatial import cKDTree

Reference: TypeAlias = np.ndarray | cKDTree


def _tree(reference: Reference) -> cKDTree | None:
    if isinstance(reference, cKDTree):
        return reference if reference.n > 0 else None
    ref = np.asarray(reference, dtype=np.float64).reshape(-1, 3)
    return cKDTree(ref) if len(ref) else None


def intersection_mask(points: np.ndarray, reference: Reference, delta_m: float) -> np.ndarray:
    """Which points lie in the intersection ``points ∩ reference`` of Eq. (2).

    A point p_k belongs to it when ``min_j ||p_k - p_j||_2 <= delta_m``.

    Parameters
    ----------
    points : (n, 3) float
    reference : (m, 3) float or cKDTree
    delta_m : float
        The threshold delta (0.003 m simulated, 0.01 m real-world).

    Returns
    -------
    (n,) bool
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tree = _tree(reference)
    if tree is None or len(pts) == 0:
        return np.zeros(len(pts), dtype=bool)
    dist, _ = tree.query(pts, k=1, distance_upper_bound=delta_m * (1 + 1e-9), workers=-1)
    return dist <= delta_m


def new_points(view: np.ndarray, accumulated: Reference, delta_m: float) -> np.ndarray:
    """P^n_{t+1} = P^c_{t+1} - (P^c_{t+1} ∩ P^a_t): the points of a view not seen before."""
    v = np.asarray(view, dtype=np.float64).reshape(-1, 3)
    return v[~intersection_mask(v, accumulated, delta_m)]


def information_gain(view: np.ndarray, accumulated: Reference, delta_m: float) -> float:
    """Self-supervised IG of a view, ``g = |P^n| / |P^c|`` (section 2.1.1, step 4).

    An empty view gains nothing (0.0); any non-empty view against an empty
    accumulated cloud gains everything (1.0).
    """
    v = np.asarray(view, dtype=np.float64).reshape(-1, 3)
    if len(v) == 0:
        return 0.0
    return float(np.count_nonzero(~intersection_mask(v, accumulated, delta_m)) / len(v))


def fuse(accumulated: np.ndarray, view: np.ndarray, delta_m: float,
         tree: cKDTree | None = None) -> np.ndarray:
    """P^a_{t+1} = P^a_t ∪ P^c_{t+1} = P^a_t + P^n_{t+1} (step 6)."""
    acc = np.asarray(accumulated, dtype=np.float64).reshape(-1, 3)
    fresh = new_points(view, acc if tree is None else tree, delta_m)
    return np.vstack([acc, fresh])


def reconstruction_ratio(ground_truth: np.ndarray, accumulated: Reference,
                         delta_m: float) -> float:
    """R = |P^o ∩ P^a| / |P^o| with the intersection of Eq. (2) (section 2.3.1)."""
    gt = np.asarray(ground_truth, dtype=np.float64).reshape(-1, 3)
    if len(gt) == 0:
        raise ValueError("the ground-truth cloud is empty: reconstruction ratio undefined")
    return float(np.count_nonzero(intersection_mask(gt, accumulated, delta_m)) / len(gt))
