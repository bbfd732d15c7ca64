"""How far the camera travels between two candidate views (ours; the paper's section 4.2
names the arm's motion as a cost its view choice ignores).

The candidates of the scenarios lie on a cylinder (S1, S2) or a semi-cylinder (RW) about a
vertical axis, and the arm moves the camera along it. A camera centre is written in
cylindrical coordinates about that axis, ``(r, phi, z)``; the path between two centres is
the arc round the axis plus the change of radius and of height::

    d = r_mean * |dphi| + |dr| + |dz|,   |dphi| in [0, pi] (the shorter way round)

with ``r_mean`` the mean of the two radii. On one cylinder ``dr = 0`` and ``d`` is the
arc on the circle plus the height change. Turning the camera in place (a tilted view at
the same centre) costs nothing. On a semi-cylinder the shorter way round never leaves
it: two views of one half-circle are less than 180 deg apart.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sslnbv.geometry.pose import Pose


def cylindrical_coordinates(positions_m: np.ndarray,
                            axis_xy_m: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    """(n, 3) ``(r_m, phi_rad, z_m)`` of (n, 3) points about the vertical axis at ``axis_xy_m``."""
    p = np.asarray(positions_m, dtype=np.float64).reshape(-1, 3)
    dx, dy = p[:, 0] - axis_xy_m[0], p[:, 1] - axis_xy_m[1]
    return np.stack([np.hypot(dx, dy), np.arctan2(dy, dx), p[:, 2]], axis=1)


def path_lengths_m(poses: Sequence[Pose], axis_xy_m: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    """(M, M) path length in metres between every pair of camera poses (module docstring).

    Parameters
    ----------
    poses : sequence of Pose
        The candidate views C.
    axis_xy_m : (2,) float
        The vertical axis the views are arranged about (``Scenario.axis_xy_m``).

    Returns
    -------
    (M, M) float
        Symmetric, zero on the diagonal.
    """
    if len(poses) == 0:
        return np.zeros((0, 0))
    r, phi, z = cylindrical_coordinates(np.stack([p.position_m for p in poses]), axis_xy_m).T
    dphi = np.abs(phi[:, None] - phi[None, :]) % (2 * np.pi)
    dphi = np.minimum(dphi, 2 * np.pi - dphi)
    r_mean = 0.5 * (r[:, None] + r[None, :])
    return r_mean * dphi + np.abs(r[:, None] - r[None, :]) + np.abs(z[:, None] - z[None, :])
