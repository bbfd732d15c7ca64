"""The one pose type of the project.

A :class:`Pose` maps camera (or body) coordinates to world coordinates. Its quaternion is
stored **x, y, z, w** (scalar last), the order of SciPy, ROS and the dataset's
``views.json``; nothing else in the code reorders components.

Camera frames follow the optical (OpenCV) convention: +z looks forward, +x right, +y down.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class Pose:
    """A rigid transform, camera-to-world.

    Attributes
    ----------
    position_m : (3,) float
        Translation in metres.
    quaternion_xyzw : (4,) float
        Unit quaternion, scalar last.
    """

    position_m: np.ndarray
    quaternion_xyzw: np.ndarray

    def __post_init__(self) -> None:
        p = np.asarray(self.position_m, dtype=np.float64).reshape(-1)
        q = np.asarray(self.quaternion_xyzw, dtype=np.float64).reshape(-1)
        if p.shape != (3,) or q.shape != (4,):
            raise ValueError(
                f"a pose needs 3 position values and 4 quaternion values (x, y, z, w), "
                f"got {p.size} and {q.size}"
            )
        norm = np.linalg.norm(q)
        if not np.all(np.isfinite(p)) or not np.isfinite(norm) or norm < 1e-9:
            raise ValueError(f"invalid pose: position {p.tolist()}, quaternion {q.tolist()}")
        object.__setattr__(self, "position_m", p)
        object.__setattr__(self, "quaternion_xyzw", q / norm)

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) rotation matrix, camera-to-world."""
        return Rotation.from_quat(self.quaternion_xyzw).as_matrix()

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous transform, camera-to-world."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.position_m
        return m

    @property
    def forward(self) -> np.ndarray:
        """(3,) unit optical axis (+z of the camera) in the world frame."""
        return self.rotation[:, 2]

    @classmethod
    def from_matrix(cls, matrix: np.ndarray) -> Pose:
        m = np.asarray(matrix, dtype=np.float64)
        if m.shape != (4, 4):
            raise ValueError(f"a pose matrix must be 4x4, got {m.shape}")
        return cls(m[:3, 3], Rotation.from_matrix(m[:3, :3]).as_quat())

    def transform(self, points: np.ndarray) -> np.ndarray:
        """Map (n, 3) points from this pose's frame to the world frame."""
        return np.dot(np.asarray(points), np.ascontiguousarray(self.rotation.T)) + self.position_m

    def inverse_transform(self, points: np.ndarray) -> np.ndarray:
        """Map (n, 3) world points into this pose's frame."""
        return np.dot(np.asarray(points) - self.position_m, self.rotation)

    def to_list(self) -> list[float]:
        """``[x, y, z, qx, qy, qz, qw]``, the row format of view files."""
        return [*self.position_m.tolist(), *self.quaternion_xyzw.tolist()]


def look_at(eye_m: np.ndarray, target_m: np.ndarray, up: np.ndarray | None = None) -> Pose:
    """Camera pose at ``eye_m`` whose optical axis points at ``target_m``.

    The image's "down" (+y) is aligned with ``-up`` (world +z by default), so images are
    upright for horizontal views.
    """
    eye = np.asarray(eye_m, dtype=np.float64)
    forward = np.asarray(target_m, dtype=np.float64) - eye
    if np.linalg.norm(forward) < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    forward /= np.linalg.norm(forward)
    up_vec = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    right = np.cross(forward, up_vec)
    if np.linalg.norm(right) < 1e-9:  # looking straight along `up`: pick any right vector
        right = np.cross(forward, np.array([1.0, 0.0, 0.0]))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.column_stack([right, down, forward])
    return Pose(eye, Rotation.from_matrix(rotation).as_quat())
