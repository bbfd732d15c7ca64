"""The replay ring buffer D (step 5)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sslnbv.learning.buffer import ReplayBatch, ReplayBuffer


def _fill(buf: ReplayBuffer, values) -> None:
    for v in values:
        buf.add(np.full((buf.n_points, 3), v), np.full(buf.n_candidates, v),
                np.full(buf.n_candidates, v), np.ones(buf.n_candidates))


def test_ring_replaces_the_oldest_first():
    buf = ReplayBuffer(3, 4, 5)
    assert len(buf) == 0
    _fill(buf, [1, 2])
    assert len(buf) == 2
    _fill(buf, [3, 4, 5])
    assert len(buf) == 3
    assert sorted(buf.target[:, 0].tolist()) == [3, 4, 5]  # 1 and 2 evicted, oldest first
    _fill(buf, [6])
    assert sorted(buf.target[:, 0].tolist()) == [4, 5, 6]


def test_sample_is_a_typed_batch_of_distinct_samples():
    buf = ReplayBuffer(10, 4, 5)
    _fill(buf, range(10))
    batch = buf.sample(10, np.random.default_rng(0))
    assert isinstance(batch, ReplayBatch)
    assert batch.points.shape == (10, 4, 3) and batch.mask.shape == (10, 5)
    assert batch.points.dtype == torch.float32
    assert sorted(batch.target[:, 0].tolist()) == list(range(10))  # without replacement
    # the four fields of one sample stay together
    assert torch.equal(batch.points[:, 0, 0], batch.view_state[:, 0])
    with pytest.raises(ValueError, match="cannot sample"):
        buf.sample(11, np.random.default_rng(0))


def test_sample_only_reads_filled_slots():
    buf = ReplayBuffer(100, 2, 3)
    _fill(buf, [7, 8])
    batch = buf.sample(2, np.random.default_rng(1))
    assert sorted(batch.target[:, 0].tolist()) == [7, 8]


def test_state_dict_round_trip():
    buf = ReplayBuffer(4, 2, 3)
    _fill(buf, [1, 2, 3, 4, 5])
    other = ReplayBuffer(4, 2, 3)
    other.load_state_dict(buf.state_dict())
    assert len(other) == 4 and other.pos == buf.pos
    for f in ("points", "view_state", "target", "mask"):
        assert np.array_equal(getattr(other, f), getattr(buf, f))
    _fill(buf, [9])
    _fill(other, [9])
    assert np.array_equal(other.target, buf.target)
    with pytest.raises(ValueError, match="buffer shape"):
        ReplayBuffer(5, 2, 3).load_state_dict(buf.state_dict())
