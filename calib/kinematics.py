"""Inverse and forward kinematics of the PRRS (HexaSlide) manipulator, vectorised over postures.

Inverse kinematics is the paper's eq. (2), chain by chain, on the branch with the minus sign (the
slider on the near side of the S joint). Forward kinematics solves IK(X) = lambda by damped Newton
with the analytic 6x6 Jacobian, warm-started, with a step limit and a backtracking line search;
a solution is accepted only in the assembly mode of its starting pose (same sign of the Jacobian
determinant, within a distance bound of the guess). Every posture reports whether it converged
and why not (`FkStatus`), and a posture that did not converge, or that jumped to another
assembly mode, is returned as NaN, never as a wrong pose.

Poses are X = [x, y, z, psi, theta, phi] (m, rad), R = R_Y(theta) R_X(psi) R_z(phi).
"""

from __future__ import annotations

import dataclasses
import enum

import numpy as np

from calib.geometry import Geometry
from calib.rotation import cross3, euler_matrix


@dataclasses.dataclass(frozen=True)
class ChainTerms:
    """Intermediate terms of eq. (2) for N postures and six chains.

    d = B_O - A0 (N, 6, 3); s = a.d; q = sqrt(l^2 - |d|^2 + s^2) (NaN where unassemblable);
    lam = s - q; n = dlambda/dB_O = (B_O - C) / (a.(B_O - C)) with C the slider point.
    """

    rot: np.ndarray
    d: np.ndarray
    s: np.ndarray
    q: np.ndarray
    lam: np.ndarray
    n: np.ndarray


def chain_terms(g: Geometry, poses: np.ndarray) -> ChainTerms:
    """Evaluate eq. (2) and dlambda/dB_O for poses (N, 6)."""
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    rot = euler_matrix(poses[:, 3], poses[:, 4], poses[:, 5])
    b_o = poses[:, None, :3] + (rot @ g.B.T).transpose(0, 2, 1)
    d = b_o - g.A0[None]
    s = (d * g.a[None]).sum(axis=2)
    q2 = g.l[None] ** 2 - (d * d).sum(axis=2) + s**2
    with np.errstate(invalid="ignore"):
        q = np.sqrt(np.where(q2 >= 0.0, q2, np.nan))
    lam = s - q
    link = d - lam[..., None] * g.a[None]
    with np.errstate(invalid="ignore", divide="ignore"):
        n = link / q[..., None]
    return ChainTerms(rot, d, s, q, lam, n)


def inverse_kinematics(g: Geometry, poses: np.ndarray) -> np.ndarray:
    """Slider positions lambda (N, 6) of poses (N, 6) by eq. (2); NaN where a chain cannot close.

    Stroke limits are not applied here (see `calib.workspace`).
    """
    return chain_terms(g, poses).lam


def pose_jacobian(g: Geometry, poses: np.ndarray, terms: ChainTerms | None = None) -> np.ndarray:
    """dlambda/dX (N, 6, 6): rows are chains, columns x, y, z, psi, theta, phi.

    The angle columns use dR/dk B = w_k x (R B), with the axes of the Euler convention in O:
    w_psi = R_Y(theta) X, w_theta = Y, w_phi = R z'; so dlambda/dk = w_k . ((R B) x n).
    """
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    t = terms if terms is not None else chain_terms(g, poses)
    rb = t.rot @ g.B.T  # (N, 3, 6): the S joints relative to P, in O
    rn = cross3(rb.transpose(0, 2, 1), t.n)  # (N, 6, 3)
    axes = np.empty((poses.shape[0], 3, 3))  # columns w_psi, w_theta, w_phi
    theta = poses[:, 4]
    axes[:, 0, 0], axes[:, 1, 0], axes[:, 2, 0] = np.cos(theta), 0.0, -np.sin(theta)
    axes[:, :, 1] = (0.0, 1.0, 0.0)
    axes[:, :, 2] = t.rot[:, :, 2]
    J = np.empty((poses.shape[0], 6, 6))
    J[:, :, :3] = t.n
    J[:, :, 3:] = rn @ axes
    return J


class FkStatus(enum.IntEnum):
    """Why a posture of `forward_kinematics` was or was not solved (the `status` array)."""

    CONVERGED = 0
    """max |IK(X) - lambda| < tol on the assembly branch of the guess, within reach of it."""
    NOT_CONVERGED = 1
    """the iteration limit was reached, or no step along Newton's direction reduced the residual
    (the joints have no solution nearby, e.g. a slider beyond any closure)."""
    NO_START = 2
    """the joints or the guess are not finite, or some chain cannot close at the guess."""
    BRANCH_JUMP = 3
    """Newton converged, but the sign of det(dlambda/dX) at the solution differs from its sign at
    the guess: the iterate crossed a parallel (type II) singularity into another assembly mode."""
    TOO_FAR = 4
    """Newton converged, but farther from the guess than `max_distance`: taken as another
    assembly mode reached around the singularities rather than through them."""


@dataclasses.dataclass(frozen=True)
class ForwardResult:
    """Forward kinematics of N postures.

    poses (N, 6): the solutions, NaN where `converged` is False; converged (N,): status is
    CONVERGED; status (N,): an `FkStatus` code per posture; iterations (N,): Newton steps taken;
    residual (N,): max |IK(X) - lambda| at the last iterate, m (small for a branch jump or a
    solution too far, which are rejected although they solve the equations).
    """

    poses: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray
    status: np.ndarray

    @property
    def all_converged(self) -> bool:
        return bool(np.all(self.converged))

    @property
    def branch_jump(self) -> np.ndarray:
        """Postures (N,) rejected because Newton left the guess's assembly mode (BRANCH_JUMP or
        TOO_FAR)."""
        return (self.status == FkStatus.BRANCH_JUMP) | (self.status == FkStatus.TOO_FAR)


def default_max_distance(g: Geometry) -> tuple[float, float]:
    """The default bound on |X - guess| of `forward_kinematics`: (L0 in position, 0.6 rad).

    L0 spans the device's spherical cap from edge to edge up to 30 deg of link tilt (the
    workspace's default limit is 20 deg: 0.36 m across for the default rig), and 0.6 rad (34 deg)
    the platform's default orientation limits (+/-6, +/-6, +/-15 deg) edge to edge, so that a
    guess anywhere in the measurement subspace reaches any posture in it. The other assembly
    modes found for the reference posture's slider positions (a search from 20,000 guesses) lie
    more than 1 rad away in orientation or more than 2 L0 in position. A workspace with wider
    orientation limits needs a wider bound.
    """
    return g.L0, 0.6


def forward_kinematics(
    g: Geometry,
    joints: np.ndarray,
    guess: np.ndarray | None = None,
    *,
    tol: float = 1e-12,
    max_iter: int = 40,
    max_step: tuple[float, float] = (0.02, 0.05),
    max_distance: tuple[float, float] | None = None,
) -> ForwardResult:
    """Poses (N, 6) whose inverse kinematics is `joints` (N, 6), by damped Newton.

    `guess` (N, 6) or (6,) is the starting pose (default: the reference posture
    (0, 0, L0, 0, 0, 0)); the solution sought is the one in the assembly mode of the guess. Each
    Newton step is limited to `max_step` (metres, radians) and halved until the residual
    decreases. A posture converges when max |IK(X) - lambda| < tol and the solution X passes two
    checks against the guess G (which the step limit alone cannot guarantee):

    - same branch: det(dlambda/dX) has the same sign at X as at G. The determinant vanishes on
      the parallel (type II) singularities, which separate the assembly modes, so a sign change
      means the iterate crossed one (status BRANCH_JUMP). A guess on a singularity (det 0) has
      no branch, and any solution from it is a jump;
    - within reach: |x - x_G, y - y_G, z - z_G| <= max_distance[0] and every Euler angle within
      max_distance[1] of the guess's (status TOO_FAR), default `default_max_distance(g)`; pass
      (inf, inf) to lift the bound. This catches a mode reached around the singularities, or
      across two of them, which the sign cannot see.

    Each chain's branch of eq. (2) (the slider on the near side of the foot of the perpendicular
    from B, q > 0) is fixed by `chain_terms` itself: no iterate can switch it, and a chain's
    branch point q = 0 is the edge of the region where that chain closes, not a door to the
    other branch. A posture that does not converge or is rejected is returned as NaN with its
    `status`, never as a wrong pose. Not modelled: cuspidal paths that change assembly mode
    without meeting a singularity, within the distance bound.
    """
    joints = np.atleast_2d(np.asarray(joints, dtype=float))
    n = joints.shape[0]
    if guess is None:
        x = np.tile([0.0, 0.0, g.L0, 0.0, 0.0, 0.0], (n, 1))
    else:
        x = np.array(np.broadcast_to(np.asarray(guess, dtype=float), (n, 6)))
    x0 = x.copy()
    reach = default_max_distance(g) if max_distance is None else max_distance
    iterations = np.zeros(n, dtype=int)
    status = np.full(n, FkStatus.NO_START, dtype=np.int8)
    residual = np.full(n, np.inf)
    sign0 = np.zeros(n)  # sign of det J at the guess, set where the first Jacobian is formed
    active = np.flatnonzero(np.all(np.isfinite(joints), axis=1) & np.all(np.isfinite(x), axis=1))
    limit = np.array([max_step[0]] * 3 + [max_step[1]] * 3)

    def evaluate(xa: np.ndarray, ja: np.ndarray) -> tuple[ChainTerms, np.ndarray, np.ndarray]:
        t = chain_terms(g, xa)
        f = t.lam - ja
        with np.errstate(invalid="ignore"):
            fn = np.max(np.abs(f), axis=1)
        return t, f, np.where(np.isfinite(fn), fn, np.inf)

    t, f, fn = evaluate(x[active], joints[active])
    status[active[np.isfinite(fn)]] = FkStatus.NOT_CONVERGED
    J: np.ndarray | None = None  # the Jacobian of the last step, rows as `active`
    for _ in range(max_iter + 1):
        residual[active] = fn
        done = fn < tol
        if np.any(done):
            hit = active[done]
            status[hit] = FkStatus.CONVERGED
            if J is not None:  # postures solved at the guess itself need no check
                td = ChainTerms(*(getattr(t, fld.name)[done] for fld in dataclasses.fields(t)))
                with np.errstate(invalid="ignore"):
                    same = sign0[hit] * np.linalg.det(pose_jacobian(g, x[hit], td)) > 0
                status[hit[~same]] = FkStatus.BRANCH_JUMP
        keep = ~done & np.isfinite(fn)
        if not np.any(keep):
            break
        active, f, fn = active[keep], f[keep], fn[keep]
        t = ChainTerms(*(getattr(t, fld.name)[keep] for fld in dataclasses.fields(ChainTerms)))
        xa, ja = x[active], joints[active]
        first = J is None
        J = pose_jacobian(g, xa, t)
        if first:
            with np.errstate(invalid="ignore"):
                sign0[active] = np.sign(np.linalg.det(J))
        step = _solve(J, -f)
        scale = np.max(np.abs(step) / limit, axis=1)
        step /= np.maximum(scale, 1.0)[:, None]
        iterations[active] += 1
        # backtracking: halve the step for the postures whose residual did not decrease
        alpha = np.ones(len(active))
        t_new, f_new, fn_new = evaluate(xa + step, ja)
        for _ in range(10):
            bad = ~(fn_new < fn)
            if not np.any(bad):
                break
            alpha[bad] *= 0.5
            tb, fb, fnb = evaluate(xa[bad] + alpha[bad, None] * step[bad], ja[bad])
            f_new[bad], fn_new[bad] = fb, fnb
            for fld in dataclasses.fields(ChainTerms):
                getattr(t_new, fld.name)[bad] = getattr(tb, fld.name)
        stuck = ~(fn_new < fn)
        x[active] = np.where(stuck[:, None], xa, xa + alpha[:, None] * step)
        fn_new[stuck] = np.inf  # a posture that cannot improve is abandoned, not returned
        t, f, fn = t_new, f_new, fn_new
        if iterations[active[0]] >= max_iter:
            residual[active] = np.where(np.isfinite(fn), fn, residual[active])
            break
    solved = np.flatnonzero(status == FkStatus.CONVERGED)
    dx = x[solved] - x0[solved]
    far = (np.linalg.norm(dx[:, :3], axis=1) > reach[0]) | (
        np.max(np.abs(dx[:, 3:]), axis=1) > reach[1]
    )
    status[solved[far]] = FkStatus.TOO_FAR
    converged = status == FkStatus.CONVERGED
    poses = np.where(converged[:, None], x, np.nan)
    return ForwardResult(poses, converged, iterations, residual, status)


def _solve(J: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Batched solve of J step = rhs, falling back to least squares for singular postures."""
    try:
        return np.linalg.solve(J, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:
        out = np.empty_like(rhs)
        for i in range(J.shape[0]):
            out[i] = np.linalg.lstsq(J[i], rhs[i], rcond=1e-12)[0]
        return out
