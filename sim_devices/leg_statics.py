"""Statics of the robot's legs: the axial force each PRRS leg carries at a pose, and the slider
offsets that put the rigid true robot where a robot whose legs stretch, whose joints have play or
whose rails are not straight stands.

Each leg runs from its carriage's joint C (on the rail, C = A0 + lambda a) to its S joint B; u is
its unit direction from C to B. The legs hold the platform against an external load (a force F
at P and a moment M about P, in O): with t_i the axial force of leg i (tension positive), the
platform's equilibrium is sum_i t_i u_i = F and sum_i t_i (R b_i x u_i) = M, a 6 x 6 system whose
matrix is the Jacobian-transpose of the leg lengths (the Jacobian-transpose stiffness model).

A leg whose length from C to B is l + dl behaves, to first order, like the rigid leg of length l
from the carriage moved by dl / (a . u) along its rail: `slider_equivalent`. Likewise a carriage
displaced by e across its rail acts like a leg longer by u . e.

Every function is pure and vectorised over postures (N, 6). Not modelled here: the legs are
two-force members (their own weight's transverse share goes straight to their ends), the
platform is rigid, and the load is the static one (no inertia: postures are measured at rest).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from calib import Geometry
from calib.kinematics import chain_terms

G = 9.80665  # m/s^2
Z = np.array([0.0, 0.0, 1.0])  # gravity's direction in O (Z points down)


class Legs(NamedTuple):
    """The legs at N poses: `u` (N, 6, 3) unit direction from carriage to S joint, `arm`
    (N, 6, 3) the S joints relative to P (R b_i, in O), `rail_cos` (N, 6) a . u, `rot` (N, 3, 3)
    the platform's orientation."""

    u: np.ndarray
    arm: np.ndarray
    rail_cos: np.ndarray
    rot: np.ndarray


def legs(g: Geometry, pose: np.ndarray) -> Legs:
    """The legs of the robot `g` at the poses (N, 6)."""
    t = chain_terms(g, np.atleast_2d(np.asarray(pose, dtype=float)))
    link = t.n * t.q[..., None]  # B - C
    u = link / g.l[None, :, None]
    arm = (t.rot @ g.B.T).transpose(0, 2, 1)
    return Legs(u, arm, np.einsum("nci,ci->nc", u, g.a), t.rot)


def weight_load(
    lg: Legs, mass_at_p: float, centre: np.ndarray, leg_mass: float
) -> tuple[np.ndarray, np.ndarray]:
    """The force at P and the moment about P (each (N, 3), in O) of the platform's load: the mass
    `mass_at_p` (kg) at `centre` (3,) in the platform frame, and half of each leg's `leg_mass`
    (kg) at its S joint."""
    n = len(lg.rot)
    c = lg.rot @ np.asarray(centre, dtype=float)
    w = mass_at_p * G * Z
    force = np.broadcast_to(w + 3.0 * leg_mass * G * Z, (n, 3)).copy()
    moment = np.cross(c, w) + 0.5 * leg_mass * G * np.cross(lg.arm.sum(axis=1), Z)
    return force, moment


def leg_forces(lg: Legs, force: np.ndarray, moment: np.ndarray) -> np.ndarray:
    """Axial forces (N, 6) of the legs (N, tension positive) that hold the platform against the
    force (N, 3) at P and the moment (N, 3) about P."""
    m = np.concatenate([lg.u, np.cross(lg.arm, lg.u)], axis=2).transpose(0, 2, 1)  # (N, 6, 6)
    rhs = np.concatenate([force, moment], axis=1)
    return np.linalg.solve(m, rhs[..., None])[..., 0]


def slider_equivalent(lg: Legs, elongation: np.ndarray) -> np.ndarray:
    """The slider offsets (N, 6) at which the rigid robot stands where the robot whose legs are
    `elongation` (N, 6) longer between carriage and S joint stands (first order)."""
    return np.asarray(elongation, dtype=float) / lg.rail_cos


def rail_normals(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit normals (6, 3) of each rail: across it horizontally (a x Z), and a x that (in the
    vertical plane of the rail)."""
    side = np.cross(a, Z)
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    return side, np.cross(a, side)
