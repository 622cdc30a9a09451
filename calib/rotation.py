"""Rotation matrices of the paper's Euler convention, vectorised over postures.

R = R_Y(theta) R_X(psi) R_z(phi): psi about the global X axis, theta about the global Y axis, phi
about the rotated local z axis. Angles in radians. Every function takes arrays of shape (N,) and
returns stacked (N, 3, 3) matrices; nothing here knows about robots.
"""

from __future__ import annotations

import numpy as np


def rot_x(t: np.ndarray) -> np.ndarray:
    """Rotations about X by the angles t, shape (N, 3, 3)."""
    c, s = np.cos(t), np.sin(t)
    o, z = np.ones_like(t), np.zeros_like(t)
    return np.stack([o, z, z, z, c, -s, z, s, c], axis=-1).reshape(*np.shape(t), 3, 3)


def rot_y(t: np.ndarray) -> np.ndarray:
    """Rotations about Y by the angles t, shape (N, 3, 3)."""
    c, s = np.cos(t), np.sin(t)
    o, z = np.ones_like(t), np.zeros_like(t)
    return np.stack([c, z, s, z, o, z, -s, z, c], axis=-1).reshape(*np.shape(t), 3, 3)


def rot_z(t: np.ndarray) -> np.ndarray:
    """Rotations about Z by the angles t, shape (N, 3, 3)."""
    c, s = np.cos(t), np.sin(t)
    o, z = np.ones_like(t), np.zeros_like(t)
    return np.stack([c, -s, z, s, c, z, z, z, o], axis=-1).reshape(*np.shape(t), 3, 3)


def _d_rot_x(t: np.ndarray) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    z = np.zeros_like(t)
    return np.stack([z, z, z, z, -s, -c, z, c, -s], axis=-1).reshape(*np.shape(t), 3, 3)


def _d_rot_y(t: np.ndarray) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    z = np.zeros_like(t)
    return np.stack([-s, z, c, z, z, z, -c, z, -s], axis=-1).reshape(*np.shape(t), 3, 3)


def _d_rot_z(t: np.ndarray) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    z = np.zeros_like(t)
    return np.stack([-s, -c, z, c, -s, z, z, z, z], axis=-1).reshape(*np.shape(t), 3, 3)


def euler_matrix(psi: np.ndarray, theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """R = R_Y(theta) R_X(psi) R_z(phi), shape (N, 3, 3)."""
    return rot_y(theta) @ rot_x(psi) @ rot_z(phi)


def euler_matrix_and_derivatives(
    psi: np.ndarray, theta: np.ndarray, phi: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """R and its partial derivatives dR/dpsi, dR/dtheta, dR/dphi, each (N, 3, 3)."""
    ry, rx, rz = rot_y(theta), rot_x(psi), rot_z(phi)
    ryx = ry @ rx
    r = ryx @ rz
    d_psi = ry @ _d_rot_x(psi) @ rz
    d_theta = _d_rot_y(theta) @ rx @ rz
    d_phi = ryx @ _d_rot_z(phi)
    return r, d_psi, d_theta, d_phi


def euler_angles(r: np.ndarray) -> np.ndarray:
    """(psi, theta, phi) of rotation matrices (N, 3, 3) in this convention, shape (N, 3).

    Valid for |psi| < 90 deg, which every reachable posture of the mechanisms here satisfies.
    """
    psi = np.arcsin(np.clip(-r[..., 1, 2], -1.0, 1.0))
    theta = np.arctan2(r[..., 0, 2], r[..., 2, 2])
    phi = np.arctan2(r[..., 1, 0], r[..., 1, 1])
    return np.stack([psi, theta, phi], axis=-1)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped into [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (3) of two arrays of the same shape: np.cross's result, by its
    three components (np.cross moves axes and checks shapes at a cost that dominates for the
    small arrays of an identification of 100 postures)."""
    out = np.empty(a.shape)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out
