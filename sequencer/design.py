"""Observability of a posture set for the identification, and optimal experiment design.

`information_blocks` gives, per posture, the 4 rows of the identification Jacobian of the
paper's output-error cost (eq. 4) at the nominal: noise-free readings of the nominal rig at that
posture, whitened by the sensors' noise exactly as `calib.identify` weights them. The rows of a
posture set stack into the Jacobian whose condition number and O1 `identifiability` reports.

`d_optimal` chooses n postures from a candidate set to maximise det(J^T J) (D-optimality; at a
fixed count this is the same as maximising O1, the geometric mean of the singular values) by a
greedy start and a DETMAX exchange (Mitchell 1974): add the best candidate, drop the posture whose
loss is smallest, until the posture just added is the one dropped. Every step is a rank-4 update
of the information matrix, applied to all candidates at once.

`a_optimal` minimises trace((J^T J)^-1) of the column-scaled Jacobian (the mean variance of the
parameters in units of their scale) by the same exchange; it recomputes the criterion of every
candidate at each step and is several times slower.

Not modelled: the information is evaluated at the nominal geometry, so a design is optimal for the
nominal rig, not for the true one; no noise beyond the sensors' (see `calib.SensorNoise`).
"""

from __future__ import annotations

import numpy as np

from calib.device import device_readings
from calib.geometry import Geometry
from calib.kinematics import inverse_kinematics
from calib.measurements import Measurements, SensorNoise
from calib.model import (
    POSE4,
    computed_pose_jacobian,
    measured_pose_jacobian,
    pose_error_whitening,
)
from calib.parameters import PARAMETER_NAMES, ParameterSpace
from calib.statistics import Identifiability, analyse_jacobian


def nominal_measurements(g: Geometry, poses: np.ndarray) -> Measurements:
    """Noise-free readings of the nominal rig at poses (N, 6)."""
    lvdt, alpha, beta = device_readings(g, poses[:, :3])
    return Measurements(inverse_kinematics(g, poses), lvdt, alpha, beta, poses[:, 5], poses)


def information_blocks(
    g: Geometry,
    poses: np.ndarray,
    free: np.ndarray | None = None,
    noise: SensorNoise | None = None,
) -> np.ndarray:
    """Whitened identification Jacobian rows (N, 4, n_free) of poses (N, 6) at the nominal.

    `free` (56,) masks the parameters to identify (default all).
    """
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    m = nominal_measurements(g, poses)
    space = ParameterSpace(g)
    p0 = space.to_vector(g)
    dxc, jinv = computed_pose_jacobian(space, p0, g, poses)
    W = pose_error_whitening(g, m, jinv, noise or SensorNoise())
    de = measured_pose_jacobian(g, m) - dxc[:, POSE4, :]
    J = np.einsum("nij,njk->nik", W, de)
    return J if free is None else J[:, :, free]


def identifiability(
    blocks: np.ndarray, free: np.ndarray | None = None, n_weak: int = 3
) -> Identifiability:
    """Condition number, O1, rank and weakest combinations of the stacked blocks (N, 4, n)."""
    names = PARAMETER_NAMES if free is None else tuple(np.asarray(PARAMETER_NAMES)[free])
    ident, _, _ = analyse_jacobian(blocks.reshape(-1, blocks.shape[2]), tuple(names), n_weak=n_weak)
    return ident


def _logdet4(m: np.ndarray) -> np.ndarray:
    sign, val = np.linalg.slogdet(m)
    return np.where(sign > 0, val, -np.inf)


class _Design:
    """The information matrix of a design and, for every candidate, S_c = G_c M^-1 G_c^T."""

    def __init__(self, G: np.ndarray, base: np.ndarray) -> None:
        self.G = G
        self.flat = G.reshape(-1, G.shape[2])
        self.M = base.copy()
        self.refresh()

    def refresh(self) -> None:
        self.Minv = np.linalg.inv(self.M)
        self.Minv = 0.5 * (self.Minv + self.Minv.T)
        GA = (self.flat @ self.Minv).reshape(self.G.shape)
        self.S = GA @ self.G.transpose(0, 2, 1)

    def update(self, c: int, sign: float) -> None:
        """Add (sign +1) or remove (sign -1) candidate c's block."""
        U = self.G[c]
        A = self.Minv @ U.T
        K = np.linalg.inv(np.eye(len(U)) + sign * (U @ A))
        self.M += sign * (U.T @ U)
        self.Minv -= sign * (A @ K @ A.T)
        GA = (self.flat @ A).reshape(len(self.G), len(U), len(U))
        self.S -= sign * ((GA @ K) @ GA.transpose(0, 2, 1))


def _scaled(blocks: np.ndarray, prior: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Blocks with unit-RMS columns over the candidates, and the scaled prior plus a tiny ridge."""
    scale = np.sqrt(np.mean(np.sum(blocks**2, axis=1), axis=0))
    scale[scale == 0] = 1.0
    G = blocks / scale
    p = G.shape[2]
    base = np.eye(p) * 1e-9
    if prior is not None:
        base = base + prior / scale[:, None] / scale[None, :]
    return G, base


def d_optimal(
    blocks: np.ndarray,
    n: int,
    *,
    prior: np.ndarray | None = None,
    max_exchanges: int | None = None,
) -> np.ndarray:
    """Indices (n,) into the candidates' blocks (C, 4, p) of a D-optimal design.

    `prior` (p, p): information already gathered (J^T J of earlier postures, unscaled), which the
    design adds to. Deterministic: ties go to the lowest index.
    """
    C = len(blocks)
    if not 0 < n <= C:
        raise ValueError(f"cannot choose {n} postures from {C} candidates")
    G, base = _scaled(blocks, prior)
    d = _Design(G, base)
    eye = np.eye(G.shape[1])
    chosen = np.zeros(C, dtype=bool)
    for k in range(n):
        gain = _logdet4(eye + d.S)
        gain[chosen] = -np.inf
        c = int(np.argmax(gain))
        chosen[c] = True
        d.update(c, +1.0)
        if k % 16 == 15:
            d.refresh()
    d.refresh()
    limit = max_exchanges if max_exchanges is not None else 10 * n
    for step in range(limit):
        if n == C:
            break
        gain = _logdet4(eye + d.S)
        gain[chosen] = -np.inf
        c = int(np.argmax(gain))
        chosen[c] = True
        d.update(c, +1.0)
        loss = _logdet4(eye - d.S)
        loss[~chosen] = -np.inf
        j = int(np.argmax(loss))
        chosen[j] = False
        d.update(j, -1.0)
        if j == c:
            break
        if step % 16 == 15:
            d.refresh()
    return np.flatnonzero(chosen)


def a_optimal(
    blocks: np.ndarray,
    n: int,
    *,
    prior: np.ndarray | None = None,
    max_exchanges: int | None = None,
) -> np.ndarray:
    """Indices (n,) of an A-optimal design (minimum trace of the scaled covariance), started from
    the D-optimal one and improved by the same add-then-drop exchange."""
    C = len(blocks)
    start = d_optimal(blocks, n, prior=prior)
    if n == C:
        return start
    G, base = _scaled(blocks, prior)
    chosen = np.zeros(C, dtype=bool)
    chosen[start] = True
    d = _Design(G, base + np.einsum("cki,ckj->ij", G[chosen], G[chosen]))
    eye = np.eye(G.shape[1])
    limit = max_exchanges if max_exchanges is not None else 4 * n

    def terms(rows: np.ndarray) -> np.ndarray:
        """T_c = G_c M^-2 G_c^T of the candidates `rows`: with A = M^-1 G_c^T, trace(K A^T A)
        is the change of trace(M^-1) when c is added (K = (I + S_c)^-1) or removed."""
        gm = (G[rows].reshape(-1, G.shape[2]) @ d.Minv).reshape(len(rows), *G.shape[1:])
        return gm @ gm.transpose(0, 2, 1)

    for _ in range(limit):
        out = np.flatnonzero(~chosen)
        drop = np.einsum("cij,cji->c", np.linalg.inv(eye + d.S[out]), terms(out))
        c = int(out[np.argmax(drop)])
        chosen[c] = True
        d.update(c, +1.0)
        inside = np.flatnonzero(chosen)
        rise = np.einsum("cij,cji->c", np.linalg.inv(eye - d.S[inside]), terms(inside))
        j = int(inside[np.argmin(rise)])
        chosen[j] = False
        d.update(j, -1.0)
        d.refresh()
        if j == c:
            break
    return np.flatnonzero(chosen)
