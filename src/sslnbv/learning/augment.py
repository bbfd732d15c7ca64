"""Rotational symmetry of a candidate set, for replay-batch augmentation (ours, not the
paper's).

S1 and S2 place their candidates on a full cylinder: 11 angles x 3 heights, every angle
looking at the axis. Turning the whole world about that axis by one angle step (the plant
and every camera with it) maps the candidate set onto itself, so a stored sample
{P^a_t, V_t, G_t} turned by k steps, its points rotated and its view indices permuted, is
a sample the robot could have measured itself, label included: the new points a camera
sees do not change when camera and plant turn together. One robot motion then teaches the
network at up to 11 candidate outputs instead of one. RW's semi-cylinder has no such
symmetry, and :func:`candidate_symmetry` says so.

The cylinder is also its own mirror image in a vertical plane through the axis: the
mirrored camera is another candidate, its image flipped left to right, and it sees the
mirror image of what the first one saw, so a mirrored state has exact labels too. The
mirrored world holds the mirror image of the plant, a plant of the other handedness
(:attr:`CandidateSymmetry.mirror`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from sslnbv.geometry.pose import Pose
from sslnbv.learning.buffer import ReplayBatch


@dataclass(frozen=True)
class CandidateSymmetry:
    """The rotations about a vertical axis that map a candidate set onto itself.

    Attributes
    ----------
    axis_xy_m : (2,) float
        The axis.
    angles_rad : (K,) float
        Rotation k turns the world by ``angles_rad[k]`` (k = 0 is the identity).
    source : (K, M) int
        ``source[k, j]``: the candidate that rotation k moves onto candidate j.
    mirror : (3, 3) float or None
        The reflection (about the axis) in a vertical plane through it that maps the set
        onto itself, each camera's image flipped left to right; None where none does.
    mirror_source : (M,) int or None
        ``mirror_source[j]``: the candidate the reflection moves onto candidate j.
    """

    axis_xy_m: np.ndarray
    angles_rad: np.ndarray
    source: np.ndarray
    mirror: np.ndarray | None = None
    mirror_source: np.ndarray | None = None

    def transform_source(self, k: int, mirrored: bool = False) -> np.ndarray:
        """(M,) ``src``: candidate j of the world mirrored (if ``mirrored``), then turned
        by rotation k, is the original candidate ``src[j]``."""
        if not mirrored:
            return self.source[k]
        return self._mirror()[1][self.source[k]]

    def transform_linear(self, k: int, mirrored: bool = False) -> np.ndarray:
        """(3, 3) linear part (about the axis) of the same map of the world."""
        linear = _rotation_z(self.angles_rad[k])
        if not mirrored:
            return linear
        return linear @ self._mirror()[0]

    def _mirror(self) -> tuple[np.ndarray, np.ndarray]:
        """(mirror, mirror_source), or a clear error where the set has no mirror."""
        if self.mirror is None or self.mirror_source is None:
            raise ValueError("this view set is not its own mirror image")
        return self.mirror, self.mirror_source


def _rotation_z(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def candidate_symmetry(candidates: tuple[Pose, ...],
                       tol_m: float = 1e-3) -> CandidateSymmetry | None:
    """The rotational symmetry of ``candidates`` about the vertical axis through their
    mean, or None where turning by 2 pi / (number of distinct angles) does not map every
    camera (position and orientation) onto another; with it the mirror symmetry in the
    vertical plane through the axis and the first candidate, where there is one."""
    pos = np.array([p.position_m for p in candidates])
    axis = pos[:, :2].mean(axis=0)
    rel = pos[:, :2] - axis
    if np.linalg.norm(rel, axis=1).min() < tol_m:
        return None
    rot = np.array([p.rotation for p in candidates])
    n = len(np.unique(np.round(np.arctan2(rel[:, 1], rel[:, 0]), 3)))
    angles = 2 * np.pi * np.arange(n) / n
    source = [_source(pos, rot, axis, _rotation_z(a), tol_m) for a in angles]
    if any(src is None for src in source):
        return None
    mirror = _reflection(float(np.arctan2(rel[0, 1], rel[0, 0])))
    # a mirrored camera looks the same way with its image's x axis reversed
    mirror_source = _source(pos, rot, axis, mirror, tol_m, flip=np.array([-1.0, 1.0, 1.0]))
    return CandidateSymmetry(axis, angles, np.array(source),
                             None if mirror_source is None else mirror, mirror_source)


def _reflection(angle_rad: float) -> np.ndarray:
    """The reflection in the vertical plane through the origin at ``angle_rad``."""
    c, s = np.cos(2 * angle_rad), np.sin(2 * angle_rad)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, 1.0]])


def _source(pos: np.ndarray, rot: np.ndarray, axis: np.ndarray, linear: np.ndarray,
            tol_m: float, flip: np.ndarray | None = None) -> np.ndarray | None:
    """``src`` with ``linear`` (about ``axis``) moving camera ``src[j]`` onto camera j,
    position and orientation (each moved camera's axes times ``flip``); None where a
    camera lands on none."""
    centre = np.array([*axis, 0.0])
    moved = (pos - centre) @ linear.T + centre
    dist = np.linalg.norm(moved[:, None, :] - pos[None, :, :], axis=-1)
    target = dist.argmin(axis=1)  # camera i moves onto camera target[i]
    turned = np.einsum("ab,ibc->iac", linear, rot) * (1.0 if flip is None else flip)
    if (dist.min(axis=1).max() > tol_m or len(set(target)) != len(pos)
            or not np.allclose(turned, rot[target], atol=1e-3)):
        return None
    src = np.empty(len(pos), dtype=np.int64)
    src[target] = np.arange(len(pos))
    return src


def turn_points(points: np.ndarray, sym: CandidateSymmetry, k: int,
                mirrored: bool = False) -> np.ndarray:
    """(N, 3) points of the world mirrored (if ``mirrored``), then turned by rotation
    ``k`` of ``sym``: the cloud of :meth:`CandidateSymmetry.transform_source`'s world.
    (N, 3 + c): the organ channels after x, y, z go with their points unchanged."""
    axis = np.array([*sym.axis_xy_m, 0.0])
    turned = (points[:, :3] - axis) @ sym.transform_linear(k, mirrored).T + axis
    return np.concatenate([turned, points[:, 3:]], axis=1)


def rotate_batch(batch: ReplayBatch, sym: CandidateSymmetry,
                 rng: np.random.Generator) -> ReplayBatch:
    """Each sample of ``batch`` turned by a random rotation of ``sym`` (k = 0 included);
    organ channels after x, y, z unchanged."""
    k = rng.integers(len(sym.angles_rad), size=len(batch.points))
    dev, dtype = batch.points.device, batch.points.dtype
    r = torch.as_tensor(np.stack([_rotation_z(a) for a in sym.angles_rad[k]]), dtype=dtype,
                        device=dev)
    axis = torch.as_tensor([*sym.axis_xy_m, 0.0], dtype=dtype, device=dev)
    xyz = (batch.points[..., :3] - axis) @ r.transpose(1, 2) + axis
    points = torch.cat([xyz, batch.points[..., 3:]], dim=-1)
    src = torch.as_tensor(sym.source[k], device=dev)
    view_state, target, mask = (torch.gather(x, 1, src)
                                for x in (batch.view_state, batch.target, batch.mask))
    return ReplayBatch(points, view_state, target, mask)
