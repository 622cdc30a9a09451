"""Inverse and forward kinematics of the PRRS (HexaSlide) manipulator, vectorised over postures.

Inverse kinematics is the paper's eq. (2), chain by chain, on the branch with the minus sign (the
slider on the near side of the S joint). Forward kinematics solves IK(X) = lambda by damped Newton
with the analytic 6x6 Jacobian, warm-started, with a step limit and a backtracking line search so
that it stays on the assembly branch of its starting pose; every posture reports whether it
converged, and a posture that did not converge is returned as NaN, never as a wrong pose.

Poses are X = [x, y, z, psi, theta, phi] (m, rad), R = R_Y(theta) R_X(psi) R_z(phi).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from calib.geometry import Geometry
from calib.rotation import euler_matrix, euler_matrix_and_derivatives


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
    """dlambda/dX (N, 6, 6): rows are chains, columns x, y, z, psi, theta, phi."""
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    t = terms if terms is not None else chain_terms(g, poses)
    _, d_psi, d_theta, d_phi = euler_matrix_and_derivatives(poses[:, 3], poses[:, 4], poses[:, 5])
    J = np.empty((poses.shape[0], 6, 6))
    J[:, :, :3] = t.n
    for k, dr in enumerate((d_psi, d_theta, d_phi)):
        J[:, :, 3 + k] = (t.n * (dr @ g.B.T).transpose(0, 2, 1)).sum(axis=2)
    return J


@dataclasses.dataclass(frozen=True)
class ForwardResult:
    """Forward kinematics of N postures.

    poses (N, 6): the solutions, NaN where `converged` is False; iterations (N,): Newton steps
    taken; residual (N,): max |IK(X) - lambda| at the last iterate, m.
    """

    poses: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray

    @property
    def all_converged(self) -> bool:
        return bool(np.all(self.converged))


def forward_kinematics(
    g: Geometry,
    joints: np.ndarray,
    guess: np.ndarray | None = None,
    *,
    tol: float = 1e-12,
    max_iter: int = 40,
    max_step: tuple[float, float] = (0.02, 0.05),
) -> ForwardResult:
    """Poses (N, 6) whose inverse kinematics is `joints` (N, 6), by damped Newton.

    `guess` (N, 6) or (6,) is the starting pose (default: the reference posture
    (0, 0, L0, 0, 0, 0));
    the solution found is the one on the branch reachable from it. Each Newton step is limited to
    `max_step` (metres, radians) and halved until the residual decreases, so the iterate cannot jump
    to another assembly mode. A posture converges when max |IK(X) - lambda| < tol.
    """
    joints = np.atleast_2d(np.asarray(joints, dtype=float))
    n = joints.shape[0]
    if guess is None:
        x = np.tile([0.0, 0.0, g.L0, 0.0, 0.0, 0.0], (n, 1))
    else:
        x = np.array(np.broadcast_to(np.asarray(guess, dtype=float), (n, 6)))
    iterations = np.zeros(n, dtype=int)
    converged = np.zeros(n, dtype=bool)
    residual = np.full(n, np.inf)
    active = np.flatnonzero(np.all(np.isfinite(joints), axis=1) & np.all(np.isfinite(x), axis=1))
    limit = np.array([max_step[0]] * 3 + [max_step[1]] * 3)

    def evaluate(xa: np.ndarray, ja: np.ndarray) -> tuple[ChainTerms, np.ndarray, np.ndarray]:
        t = chain_terms(g, xa)
        f = t.lam - ja
        with np.errstate(invalid="ignore"):
            fn = np.max(np.abs(f), axis=1)
        return t, f, np.where(np.isfinite(fn), fn, np.inf)

    t, f, fn = evaluate(x[active], joints[active])
    for _ in range(max_iter + 1):
        residual[active] = fn
        done = fn < tol
        converged[active[done]] = True
        keep = ~done & np.isfinite(fn)
        if not np.any(keep):
            break
        active, f, fn = active[keep], f[keep], fn[keep]
        t = ChainTerms(*(getattr(t, fld.name)[keep] for fld in dataclasses.fields(ChainTerms)))
        xa, ja = x[active], joints[active]
        J = pose_jacobian(g, xa, t)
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
    poses = np.where(converged[:, None], x, np.nan)
    return ForwardResult(poses, converged, iterations, residual)


def _solve(J: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Batched solve of J step = rhs, falling back to least squares for singular postures."""
    try:
        return np.linalg.solve(J, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:
        out = np.empty_like(rhs)
        for i in range(J.shape[0]):
            out[i] = np.linalg.lstsq(J[i], rhs[i], rcond=1e-12)[0]
        return out
