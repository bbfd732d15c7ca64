"""The circular replay buffer D of SSL-NBV (step 5 of section 2.1.1).

A preallocated ring of capacity l: when full, the oldest sample is replaced by the
newest. The same buffer holds PC-NBV's strongly supervised data set (mask all ones).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch


class ReplayBatch(NamedTuple):
    """A batch of training samples b_t = {P^a_t, V_t, G_t} with the Eq. 5 mask."""

    points: torch.Tensor
    """(B, n_points, 3 + c) float32: points sampled from P^a_t, with the network's c organ
    channels (c = 0 for PC-NBV's xyz input)."""
    view_state: torch.Tensor
    """(B, M) float32: V_t, 1 for visited candidates."""
    target: torch.Tensor
    """(B, M) float32: G_t (weak: zero except at the executed view)."""
    mask: torch.Tensor
    """(B, M) float32: a_i of Eq. 5 (one-hot weak, all ones strong)."""


class ReplayBuffer:
    """Preallocated ring buffer of (points, view_state, target, mask) samples.

    Parameters
    ----------
    capacity : int
        l, the most samples held.
    n_points : int
        Points per sample.
    n_candidates : int
        M.
    point_dims : int
        Channels of each stored point: 3 (x, y, z), plus the network's organ channels
        (:attr:`~sslnbv.learning.config.NetworkConfig.in_channels`).
    """

    _FIELDS = ("points", "view_state", "target", "mask")

    def __init__(self, capacity: int, n_points: int, n_candidates: int,
                 point_dims: int = 3) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity, self.n_points, self.n_candidates = capacity, n_points, n_candidates
        self.point_dims = point_dims
        self.points = np.zeros((capacity, n_points, point_dims), dtype=np.float32)
        self.view_state = np.zeros((capacity, n_candidates), dtype=np.float32)
        self.target = np.zeros((capacity, n_candidates), dtype=np.float32)
        self.mask = np.zeros((capacity, n_candidates), dtype=np.float32)
        self.pos = 0
        """Slot the next sample is written to."""
        self.full = False

    def __len__(self) -> int:
        return self.capacity if self.full else self.pos

    def add(self, points: np.ndarray, view_state: np.ndarray, target: np.ndarray,
            mask: np.ndarray) -> None:
        """Store one sample, overwriting the oldest when full.

        points : (n_points, point_dims), view_state, target, mask : (M,).
        """
        i = self.pos
        self.points[i] = points
        self.view_state[i] = view_state
        self.target[i] = target
        self.mask[i] = mask
        self.pos = (i + 1) % self.capacity
        self.full = self.full or self.pos == 0

    def relabel(self, view: int, values: list[float]) -> None:
        """Label ``view`` with ``values`` in the ``len(values)`` samples stored last,
        oldest first, and unmask it there (hindsight labels, ``SSLConfig.hindsight``).
        Values of samples the ring has already overwritten are dropped."""
        n = min(len(values), len(self))
        slots = (self.pos - n + np.arange(n)) % self.capacity
        self.target[slots, view] = values[len(values) - n:]
        self.mask[slots, view] = 1.0

    def get(self, indices: np.ndarray, device: torch.device | None = None) -> ReplayBatch:
        """The samples at ``indices`` (B,) as tensors on ``device``."""
        return ReplayBatch(*(torch.as_tensor(getattr(self, f)[indices], device=device)
                             for f in self._FIELDS))

    def sample(self, batch_size: int, rng: np.random.Generator,
               device: torch.device | None = None) -> ReplayBatch:
        """A random subset B_t of ``batch_size`` distinct samples (step 7)."""
        if batch_size > len(self):
            raise ValueError(f"cannot sample {batch_size} from a buffer of {len(self)}")
        return self.get(rng.choice(len(self), size=batch_size, replace=False), device)

    def state_dict(self) -> dict:
        """Contents and write position, as tensors (loadable with ``weights_only``)."""
        n = len(self)
        state: dict[str, Any] = {f: torch.from_numpy(getattr(self, f)[:n].copy())
                                 for f in self._FIELDS}
        state.update(capacity=self.capacity, pos=self.pos, full=self.full,
                     n_points=self.n_points, n_candidates=self.n_candidates,
                     point_dims=self.point_dims)
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore from :meth:`state_dict`; shapes must match this buffer (a state
        written before organ channels holds 3 channels a point)."""
        shape = (state["capacity"], state["n_points"], state["n_candidates"],
                 int(state.get("point_dims", 3)))
        mine = (self.capacity, self.n_points, self.n_candidates, self.point_dims)
        if shape != mine:
            raise ValueError(f"buffer shape (capacity, n_points, M, point channels) = "
                             f"{shape} in the checkpoint, expected {mine}")
        n = len(state["points"])
        for f in self._FIELDS:
            getattr(self, f)[:n] = state[f].numpy()
        self.pos, self.full = int(state["pos"]), bool(state["full"])
