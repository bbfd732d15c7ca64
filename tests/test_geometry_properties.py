"""Properties of Eq. 2, fusion and R (geometry/metrics.py), on random small clouds.

Points lie on a coarse grid around delta, so clouds overlap, touch at exactly delta and
miss each other in every example.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from sslnbv.geometry.metrics import (
    LABELS,
    ViewNovelty,
    count_scale,
    fuse,
    information_gain,
    intersection_mask,
    new_points,
    reconstruction_ratio,
)

DELTA = 0.003
SETTINGS = settings(max_examples=60, deadline=None)


def clouds(min_size: int = 0, max_size: int = 25) -> st.SearchStrategy[np.ndarray]:
    """(n, 3) clouds on a 1.5 mm grid in a 1.2 cm cube: neighbours at 0, delta and more."""
    n = st.integers(min_size, max_size)
    return n.flatmap(lambda k: arrays(np.int64, (k, 3), elements=st.integers(0, 8))).map(
        lambda a: a * (DELTA / 2))


def permuted(cloud: np.ndarray, seed: int) -> np.ndarray:
    return cloud[np.random.default_rng(seed).permutation(len(cloud))]


@SETTINGS
@given(clouds(), clouds())
def test_ig_lies_in_0_1(view, accumulated):
    assert 0.0 <= information_gain(view, accumulated, DELTA) <= 1.0


@SETTINGS
@given(clouds(min_size=1), clouds(), clouds())
def test_r_never_falls_under_fusion(ground_truth, accumulated, view):
    before = reconstruction_ratio(ground_truth, accumulated, DELTA)
    after = reconstruction_ratio(ground_truth, fuse(accumulated, view, DELTA), DELTA)
    assert after >= before


@SETTINGS
@given(clouds(min_size=1))
def test_a_cloud_against_itself_has_no_new_points(cloud):
    assert len(new_points(cloud, cloud, DELTA)) == 0
    assert information_gain(cloud, cloud, DELTA) == 0.0


@SETTINGS
@given(clouds(), clouds())
def test_fusion_is_idempotent(accumulated, view):
    once = fuse(accumulated, view, DELTA)
    assert np.array_equal(fuse(once, view, DELTA), once)


@SETTINGS
@given(clouds(min_size=1), clouds(), st.integers(0, 2**32 - 1))
def test_labels_are_invariant_to_point_order(view, accumulated, seed):
    scale = count_scale(DELTA)

    def labels(v: np.ndarray, acc: np.ndarray) -> dict[str, float]:
        novelty = ViewNovelty(v, ~intersection_mask(v, acc, DELTA), len(acc), scale)
        return {name: fn(novelty) for name, fn in LABELS.items()}

    shuffled = labels(permuted(view, seed), permuted(accumulated, seed + 1))
    original = labels(view, accumulated)
    assert shuffled.keys() == original.keys()
    for name, value in original.items():
        assert np.isclose(shuffled[name], value, rtol=1e-12, atol=0), name
