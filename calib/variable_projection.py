"""Gauss-Newton steps with per-posture nuisance unknowns eliminated, in time linear in postures.

The ik-residual problem has residuals r_n (6) per posture that depend on the shared parameters p
(nf) and on two unknowns q_n (psi, theta) of that posture only, so its Jacobian is
[Jp | blockdiag(Jq_n)]. The Gauss-Newton step minimising |r + Jp dp + Jq dq|^2 splits exactly:
with Jq_n = Q_n R_n (a 6x2 QR per posture) and P_n = I - Q_n Q_n^T,

- dp solves the reduced problem min |P r + P Jp dp| (the variable-projection Jacobian P Jp of
  Kaufman; a dense (6N, nf) least-squares problem by its normal equations), and
- dq_n = -R_n^-1 Q_n^T (r_n + Jp_n dp), a 2x2 triangular solve per posture.

This is the same step as a dense or sparse solve of the whole (6N, nf + 2N) system, formed in
O(N nf^2) time and O(N nf) memory instead. The reduced problem's normal matrix is formed without
P Jp: (P Jp)^T (P Jp) = Jp^T Jp - B^T B with B_n = Q_n^T Jp_n (2, nf), and its right-hand side
(P Jp)^T (P r) = Jp^T (P r), so the (6N, nf) Jacobian is read three times and never copied (at
10,000 postures it is 27 MB, beyond the caches). The subtraction loses relative accuracy in a
column that the tilts nearly explain by the ratio of its norm to its projected norm; the
gradient Jp^T (P r), which fixes the optimum, is formed without it.

What it does not do: it needs every R_n regular (the tilt columns of a posture independent; a
posture where they are not raises RankDeficientError, as a rank-deficient reduced Jacobian does)
and handles no bounds (those are the driver's).
"""

from __future__ import annotations

import numpy as np

from calib.gauss_newton import RankDeficientError, normal_matrix_step


def eliminated_step(
    r: np.ndarray, jp: np.ndarray, jq: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The Gauss-Newton step of residuals r (N, k) with parameter block jp (N, k, nf) and
    per-posture nuisance block jq (N, k, 2): (dp (nf,), dq (N, 2), the scaled reduced gradient
    (nf,), the cost decrease the linear model predicts for the whole step)."""
    q, rq = np.linalg.qr(jq)  # (N, k, 2), (N, 2, 2)
    diag = np.abs(np.diagonal(rq, axis1=1, axis2=2))
    if not np.all(diag > 1e-12 * np.max(diag, initial=0.0)):
        raise RankDeficientError("a posture's nuisance columns are dependent")
    qt = q.transpose(0, 2, 1)
    qr_ = qt @ r[:, :, None]  # (N, 2, 1)
    r_red = r - (q @ qr_)[:, :, 0]
    nf = jp.shape[2]
    flat = jp.reshape(-1, nf)
    b = (qt @ jp).reshape(-1, nf)  # (2N, nf)
    dp, g, predicted_p = normal_matrix_step(flat.T @ flat - b.T @ b, flat.T @ r_red.ravel())
    rhs = qr_[:, :, 0] + (b @ dp).reshape(-1, 2)
    dq = -np.linalg.solve(rq, rhs[:, :, None])[:, :, 0]
    predicted = predicted_p + 0.5 * float(np.sum(qr_**2))
    return dp, dq, g, predicted
