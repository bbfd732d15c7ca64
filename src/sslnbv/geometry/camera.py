"""Pinhole camera model (square pixels) and its rays."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from sslnbv.geometry.pose import Pose


@dataclass(frozen=True)
class CameraIntrinsics:
    """A pinhole depth camera. Defaults are L515-like (section 2.1.3).

    640 x 480 px with a 70 degree horizontal FOV gives about 55 degrees vertically.
    """

    width_px: int = 640
    """Image width in pixels."""
    height_px: int = 480
    """Image height in pixels."""
    hfov_deg: float = 70.0
    """Horizontal field of view in degrees; pixels are square."""
    near_m: float = 0.05
    """Closest measurable depth (range clip)."""
    far_m: float = 1.5
    """Farthest measurable depth (range clip)."""

    def __post_init__(self) -> None:
        if self.width_px < 1 or self.height_px < 1:
            raise ValueError(f"camera size must be positive, got {self.width_px}x{self.height_px}")
        if not 0.0 < self.hfov_deg < 180.0:
            raise ValueError(f"hfov_deg must be in (0, 180), got {self.hfov_deg}")
        if not 0.0 <= self.near_m < self.far_m:
            raise ValueError(f"need 0 <= near_m < far_m, got {self.near_m}, {self.far_m}")

    @property
    def focal_px(self) -> float:
        return 0.5 * self.width_px / np.tan(np.radians(self.hfov_deg) / 2.0)

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) intrinsic matrix K (principal point at the image centre)."""
        f = self.focal_px
        return np.array([[f, 0.0, self.width_px / 2], [0.0, f, self.height_px / 2],
                         [0.0, 0.0, 1.0]])

    @property
    def vfov_deg(self) -> float:
        return float(2.0 * np.degrees(np.arctan(0.5 * self.height_px / self.focal_px)))

    def pixel_directions(self) -> np.ndarray:
        """(h*w, 3) read-only ray directions in the camera frame with unit z (depth = t)."""
        return _pixel_directions(self.width_px, self.height_px, self.focal_px)


@lru_cache(maxsize=8)
def _pixel_directions(width_px: int, height_px: int, focal_px: float) -> np.ndarray:
    # cached: every capture of a camera reuses the same 300k directions
    u = (np.arange(width_px) + 0.5 - 0.5 * width_px) / focal_px
    v = (np.arange(height_px) + 0.5 - 0.5 * height_px) / focal_px
    uu, vv = np.meshgrid(u, v)
    dirs = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], axis=1)
    dirs.setflags(write=False)
    return dirs


def camera_rays(intrinsics: CameraIntrinsics, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """World-frame rays of every pixel.

    Returns
    -------
    origin_m : (3,) float
        The camera centre.
    directions : (h*w, 3) float
        Directions scaled so that a ray parameter ``t`` equals the depth along the optical
        axis (not the Euclidean range).
    """
    # np.dot with a contiguous matrix: ten times faster than `@` for (n, 3) x (3, 3) here
    rot_t = np.ascontiguousarray(pose.rotation.T)
    return pose.position_m.copy(), np.dot(intrinsics.pixel_directions(), rot_t)
