"""The device's own coordinates of a pose, in which the trajectories are interpolated.

q = [alpha, beta, xi, psi, theta, phi]: alpha, beta are the device link's inclinations (the upper
U joint's angles, the paper's eq. 3 with the nominal gamma), psi, theta, phi the platform's
orientation, and xi the link length as a fraction of the radial band that the margins allow at
the link's tilt (0 at its inner edge, 1 at its outer edge; see `subspace.radial_band`).

A straight line in q keeps the LVDT inside its band and, for gamma = 90 deg, the link's tilt no
larger than at its ends (the set cos(alpha) cos(beta) >= c is convex), whereas a straight line in
Cartesian space cuts through the inside of the device's thin spherical shell.
"""

from __future__ import annotations

import numpy as np

from calib.device import device_readings, link_direction
from calib.geometry import Geometry
from sequencer.limits import Limits
from sequencer.subspace import radial_band


def _fraction(r: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    width = hi - lo
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(width > 1e-12, (r - lo) / np.where(width > 1e-12, width, 1.0), 0.5)


def to_device(g: Geometry, limits: Limits, poses: np.ndarray) -> np.ndarray:
    """Device coordinates (N, 6) of poses (N, 6)."""
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    _, alpha, beta = device_readings(g, poses[:, :3])
    r = np.linalg.norm(poses[:, :3], axis=1)
    tilt = np.arccos(np.clip(poses[:, 2] / r, -1.0, 1.0))
    lo, hi = radial_band(g, limits, tilt)
    xi = _fraction(r, lo, hi)
    return np.column_stack([alpha, beta, xi, poses[:, 3:]])


def from_device(g: Geometry, limits: Limits, q: np.ndarray) -> np.ndarray:
    """Poses (N, 6) of device coordinates q (N, 6)."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    u = link_direction(q[:, 0], q[:, 1], g.gamma)
    tilt = np.arccos(np.clip(u[:, 2], -1.0, 1.0))
    lo, hi = radial_band(g, limits, tilt)
    r = lo + q[:, 2] * (hi - lo)
    return np.column_stack([r[:, None] * u, q[:, 3:]])
