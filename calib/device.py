"""Kinematics of the U-P-S measurement device, the paper's eq. (3) and its inverse.

The device link runs from O (upper U joint) to P (lower U joint); its length is L0 + Lm, Lm being
the LVDT reading. alpha is the link's inclination about the global X axis, beta about an axis at
angle gamma from X. Everything is vectorised over postures, SI units and radians.

Not modelled: U-joint offsets (the joint centres are points), link bending under its 11 kg weight,
inclinometer cross-axis sensitivity.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from calib.geometry import Geometry


def _trig(alpha: np.ndarray, beta: np.ndarray, gamma: float):
    return np.sin(alpha), np.cos(alpha), np.sin(beta), np.cos(beta), np.sin(gamma), np.cos(gamma)


def link_direction(alpha: np.ndarray, beta: np.ndarray, gamma: float) -> np.ndarray:
    """Unit vector from O towards P, shape (N, 3), eq. (3) divided by L0 + Lm."""
    sa, ca, sb, cb, sg, cg = _trig(np.asarray(alpha, float), np.asarray(beta, float), gamma)
    ux = -sg * cg * sa * (1.0 - cb) + sg * sb * ca
    uy = -sa + sa * cg**2 - sa * cb * cg**2 - cg * sb * ca
    uz = -cg * sb * sa + cb * ca
    return np.stack([ux, uy, uz], axis=-1)


class DirectionDerivatives(NamedTuple):
    """Partial derivatives of the link direction, each of shape (N, 3)."""

    d_alpha: np.ndarray
    d_beta: np.ndarray
    d_gamma: np.ndarray


def link_direction_derivatives(
    alpha: np.ndarray, beta: np.ndarray, gamma: float
) -> DirectionDerivatives:
    """d(direction)/d(alpha, beta, gamma), analytic."""
    sa, ca, sb, cb, sg, cg = _trig(np.asarray(alpha, float), np.asarray(beta, float), gamma)
    d_alpha = np.stack(
        [
            -sg * cg * ca * (1.0 - cb) - sg * sb * sa,
            -ca + ca * cg**2 - ca * cb * cg**2 + cg * sb * sa,
            -cg * sb * ca - cb * sa,
        ],
        axis=-1,
    )
    d_beta = np.stack(
        [
            -sg * cg * sa * sb + sg * cb * ca,
            sa * sb * cg**2 - cg * cb * ca,
            -cg * cb * sa - sb * ca,
        ],
        axis=-1,
    )
    d_gamma = np.stack(
        [
            -(cg**2 - sg**2) * sa * (1.0 - cb) + cg * sb * ca,
            -2.0 * sa * sg * cg + 2.0 * sa * cb * sg * cg + sg * sb * ca,
            sg * sb * sa,
        ],
        axis=-1,
    )
    return DirectionDerivatives(d_alpha, d_beta, d_gamma)


def device_position(
    g: Geometry, lvdt: np.ndarray, alpha: np.ndarray, beta: np.ndarray
) -> np.ndarray:
    """Position of P in O from the device readings, eq. (3), shape (N, 3)."""
    length = g.L0 + np.asarray(lvdt, dtype=float)
    return length[..., None] * link_direction(alpha, beta, g.gamma)


class DevicePositionJacobian(NamedTuple):
    """Derivatives of eq. (3), each (N, 3): by the readings and by the device parameters."""

    d_lvdt: np.ndarray
    d_alpha: np.ndarray
    d_beta: np.ndarray
    d_L0: np.ndarray
    d_gamma: np.ndarray


def device_position_jacobian(
    g: Geometry, lvdt: np.ndarray, alpha: np.ndarray, beta: np.ndarray
) -> DevicePositionJacobian:
    """Analytic partial derivatives of `device_position`."""
    length = (g.L0 + np.asarray(lvdt, dtype=float))[..., None]
    u = link_direction(alpha, beta, g.gamma)
    d = link_direction_derivatives(alpha, beta, g.gamma)
    return DevicePositionJacobian(u, length * d.d_alpha, length * d.d_beta, u, length * d.d_gamma)


def device_readings(
    g: Geometry, position: np.ndarray, *, tol: float = 1e-15, max_iter: int = 30
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of eq. (3): the (lvdt, alpha, beta) that place P at `position` (N, 3).

    Solved by Gauss-Newton on the unit direction, started from the closed form for gamma = 90 deg.
    Returns three arrays of shape (N,). Raises ValueError if it does not converge (a direction
    outside the hemisphere below O, where eq. (3) has no solution near the start).
    """
    p = np.atleast_2d(np.asarray(position, dtype=float))
    norm = np.linalg.norm(p, axis=1)
    u = p / norm[:, None]
    alpha = -np.arcsin(np.clip(u[:, 1], -1.0, 1.0))
    beta = np.arctan2(u[:, 0], u[:, 2])
    for _ in range(max_iter):
        r = link_direction(alpha, beta, g.gamma) - u
        d = link_direction_derivatives(alpha, beta, g.gamma)
        J = np.stack([d.d_alpha, d.d_beta], axis=-1)  # (N, 3, 2)
        step = np.linalg.solve(J.transpose(0, 2, 1) @ J, -(J.transpose(0, 2, 1) @ r[..., None]))[
            ..., 0
        ]
        alpha = alpha + step[:, 0]
        beta = beta + step[:, 1]
        if np.max(np.abs(step), initial=0.0) < tol:
            break
    residual = np.max(np.abs(link_direction(alpha, beta, g.gamma) - u), initial=0.0)
    if not residual < 1e-12:
        raise ValueError(
            f"inverse of the device equation did not converge (residual {residual:.3g})"
        )
    return norm - g.L0, alpha, beta
