"""Exact kinematics of the measurement device as built: two U joints whose pins need not meet, a
telescopic link, an inclinometer that senses gravity, a rotary encoder behind the lower U joint.

The paper's eq. (3) treats the device as a line from O to P whose direction is given by two
rotation angles. This module instead follows the physical chain, so that the simulator can tell
what each sensor of the real device reads. Definitions (base frame O as in the paper: Z along
gravity, pointing down; all vectors in O unless said otherwise):

- Upper U joint. Pin 1 is fixed in the base, through O, along n = (cos gamma, sin gamma, 0)
  (gamma of the true geometry; 90 deg nominally, so n = Y). Turning it by `q_beta` gives the
  frame F1 = R_n(q_beta). Pin 2 is carried by it, along F1 x, and crosses the line through O
  along F1 z at the distance `d_upper` below O (the U-joint offset: the pins' common normal;
  positive towards P, 0 when the pins intersect). Turning pin 2 by `q_alpha` gives the link's
  frame R_L = R_n(q_beta) R_X(q_alpha); the link's axis is u = R_L z. With d_upper = 0, eq. (3)
  with alpha = q_alpha, beta = q_beta is exactly the direction of OP: the paper's alpha, beta
  are these pin angles.
- Link. Its axis runs from pin 2's crossing point A2 = O + d_upper F1 z along u; pin 3 of the
  lower U joint crosses it at Q = A2 + (L0 + Lm) u, L0 being the true geometry's L0 and Lm the
  LVDT's displacement. So L0 + Lm is the distance between pins 2 and 3, not |OP|.
- Lower U joint. Pin 3 is fixed in the link along R_L R_z(k) y, the link's y turned by the
  `lower_axis` k about the link's axis (k = 0: the pins of the link's two yokes a quarter turn
  apart; k = 90 deg: pin 3 parallel to pin 2, the yokes in phase); turning it by `p1` gives
  F3 = R_L R_z(k) R_Y(p1). Pin 4 is carried by it along F3 x and crosses the line through Q
  along F3 z at `d_lower` beyond Q (the lower offset, positive towards the platform). P, the
  origin of the platform frame, is that crossing point, P = Q + d_lower F3 z, and the rotary
  encoder's axis, the platform's z', passes through it. Turning pin 4 by `p2` gives the encoder
  housing's frame R_M = F3 R_X(p2) R_z(-k), whose z is z' (and which is R_L at home).
  This is the chain of the extended identification model (`calib.extension`) with its
  `encoder.lower_axis` = k and `encoder.upper_axis` = 0; its L0 is the distance O-P at home,
  ours plus d_upper + d_lower.
- Rotary encoder. It reads the angle of the platform about z' relative to the encoder housing:
  R = R_M R_z(phi_enc). The paper's phi (the Euler angle of R = R_Y(theta) R_X(psi) R_z(phi))
  is measured from R_Y(theta) R_X(psi), not from R_M; the two differ by a spin that the U
  joints' angles produce (second order in the tilts, zero when link and platform are level).
- Inclinometer. A biaxial sensor on the link's upper part; each axis senses the component of
  gravity along its sensitive axis, sin(angle) = s . Z. In the link frame the alpha axis's
  sensitive direction is y (tilting about x raises it) and the beta axis's is
  (-sin gamma, cos gamma, 0) (tilting about n raises it). With pins 1 and 2 turned, the beta
  axis reads q_beta exactly (for gamma = 90 deg; otherwise it also senses cos(gamma)
  sin(q_alpha), the axes being gamma apart), but the alpha axis reads asin(sin q_alpha cos
  q_beta), not q_alpha: eq. (3) takes an inclinometer's readings for the pin angles.

Every function is vectorised over postures and pure. Not modelled here: joint clearances, the
pins' own angular errors (non-perpendicular pins other than through gamma), elastic deflections
(see `sim_devices.effects` for the link's sag).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from calib import Geometry
from calib.device import device_readings
from calib.rotation import euler_matrix, rot_x, rot_y, rot_z

Z = np.array([0.0, 0.0, 1.0])


def axis_rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations (N, 3, 3) by `angle` (N,) about the unit `axis` (3,) or axes (N, 3)."""
    k = np.broadcast_to(np.asarray(axis, dtype=float), (*np.shape(angle), 3))
    c, s = np.cos(angle)[..., None, None], np.sin(angle)[..., None, None]
    kx = np.zeros((*np.shape(angle), 3, 3))
    kx[..., 0, 1], kx[..., 0, 2], kx[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    kx[..., 1, 0], kx[..., 2, 0], kx[..., 2, 1] = k[..., 2], -k[..., 1], k[..., 0]
    outer = k[..., :, None] * k[..., None, :]
    return c * np.eye(3) + s * kx + (1.0 - c) * outer


def pin1_axis(gamma: float) -> np.ndarray:
    """Direction of the upper U joint's base-fixed pin, (cos gamma, sin gamma, 0)."""
    return np.array([np.cos(gamma), np.sin(gamma), 0.0])


def link_frame(q_alpha: np.ndarray, q_beta: np.ndarray, gamma: float) -> np.ndarray:
    """R_L = R_n(q_beta) R_X(q_alpha), (N, 3, 3)."""
    return axis_rotation(pin1_axis(gamma), q_beta) @ rot_x(q_alpha)


class DeviceJoints(NamedTuple):
    """The device's joint values at a set of platform poses (each (N,) or (N, 3, 3))."""

    q_alpha: np.ndarray  # pin 2
    q_beta: np.ndarray  # pin 1
    stroke: np.ndarray  # L0 + Lm: distance between pins 2 and 3 (m)
    p1: np.ndarray  # pin 3 (along the link's y)
    p2: np.ndarray  # pin 4
    link: np.ndarray  # R_L
    housing: np.ndarray  # R_M, the encoder housing


def solve_joints(
    g: Geometry,
    pose: np.ndarray,
    d_upper: float = 0.0,
    d_lower: float = 0.0,
    lower_axis: float = 0.0,
    iterations: int = 5,
) -> DeviceJoints:
    """The device's joint values at the platform poses (N, 6) of the true geometry `g`.

    Solved by fixed-point iteration on the link's direction (each pass removes all but about
    max(|d|) / |OP| of the remaining error: five passes leave far below a nanometre for offsets
    under a millimetre); exact in one pass when both offsets are 0.
    """
    pose = np.atleast_2d(np.asarray(pose, dtype=float))
    p = pose[:, :3]
    w = euler_matrix(pose[:, 3], pose[:, 4], pose[:, 5])[..., :, 2]  # z' in O
    n1 = pin1_axis(g.gamma)
    target = p.copy()
    passes = iterations if (d_upper or d_lower) else 1
    turn = rot_z(np.array(lower_axis))
    for _ in range(passes):
        _, q_alpha, q_beta = device_readings(g, target)
        f1 = axis_rotation(n1, q_beta)
        r_l = f1 @ rot_x(q_alpha)
        w_l = np.einsum("nji,nj->ni", r_l @ turn, w)  # z' in the link frame turned by k
        p2 = -np.arcsin(np.clip(w_l[:, 1], -1.0, 1.0))
        p1 = np.arctan2(w_l[:, 0], w_l[:, 2])
        f3 = r_l @ turn @ rot_y(p1)
        a2 = d_upper * f1[..., :, 2]
        q = p - d_lower * f3[..., :, 2]
        target = q - a2
    stroke = np.linalg.norm(target, axis=1)
    housing = f3 @ rot_x(p2) @ turn.T
    return DeviceJoints(q_alpha, q_beta, stroke, p1, p2, r_l, housing)


def encoder_angle(pose: np.ndarray, housing: np.ndarray) -> np.ndarray:
    """What the rotary encoder reads (N,): the platform's angle about z' relative to the encoder
    housing R_M (R = R_M R_z(phi_enc)), unwrapped onto the Euler phi's turn."""
    pose = np.atleast_2d(np.asarray(pose, dtype=float))
    r = euler_matrix(pose[:, 3], pose[:, 4], pose[:, 5])
    rel = np.einsum("nji,njk->nik", housing, r)
    spin = np.arctan2(rel[:, 1, 0], rel[:, 0, 0])
    return pose[:, 5] + np.angle(np.exp(1j * (spin - pose[:, 5])))


def sensitive_axes(gamma: float) -> np.ndarray:
    """The inclinometer's sensitive directions in the link frame, rows (alpha axis, beta axis)."""
    return np.array([[0.0, 1.0, 0.0], [-np.sin(gamma), np.cos(gamma), 0.0]])


def gravity_components(sensor_frame: np.ndarray, gamma: float) -> np.ndarray:
    """s . Z of the inclinometer's two sensitive axes (N, 2) for the sensor's frame (N, 3, 3)."""
    s = np.einsum("nij,aj->nai", sensor_frame, sensitive_axes(gamma))
    return s[..., 2]
