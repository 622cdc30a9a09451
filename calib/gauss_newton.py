"""Undamped Gauss-Newton for the interior of a box, with backtracking, for identification.

`gauss_newton` minimises 0.5 |r(x)|^2 with a caller-supplied Gauss-Newton step (the least-squares
solution of J dx = -r at an accepted iterate), halving the step until the cost decreases and the
residuals are finite (a trial step that makes a posture unassemblable returns non-finite
residuals). It stops with tests like those of scipy's `least_squares`: the decrease the linear
model predicts for the next step, or the decrease of the last step, is less than ftol of the cost;
or the step is shorter than xtol (xtol + |x|); or the gradient's scaled max-norm is below gtol.
When the prediction stops it, the last iterate is returned without that last (tiny) step, so the
solution is a point where the Jacobian was formed (the fk problem's statistics reuse it).

What it does not do: it handles no active bound, no robust loss and no rank deficiency. When a
step would leave the box [lower, upper], when the step solver reports a (numerically)
rank-deficient Jacobian, when backtracking finds no decrease, or when max_nfev is reached, it
returns `fallback` with the reason, and the caller solves the problem with `least_squares` as
before. Near an interior optimum of a full-rank problem both reach the same point; the fast
path is only a faster route to it.

`normal_equation_step` is the dense step: the normal equations of the column-scaled Jacobian
by Cholesky (the scaled condition number must stay below 1e6 so that squaring it loses no more
than about half the digits of the step; the fixed point J^T r = 0 is formed to rounding, so the
step's error slows convergence by a little and does not move the optimum).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import scipy.linalg
import scipy.linalg.lapack

MAX_SCALED_CONDITION = 1e6
"""Above this condition number of the column-scaled Jacobian a step is not trusted: fall back."""


class RankDeficientError(Exception):
    """The Jacobian is numerically rank-deficient: the Gauss-Newton step is not unique."""


@dataclasses.dataclass(frozen=True)
class GaussNewtonResult:
    """Outcome of `gauss_newton`, with the fields of scipy's OptimizeResult that identify uses.

    x, fun: the last accepted iterate and its residuals; nfev: residual evaluations; njev: steps
    formed (Jacobians); fallback: why the caller must solve with least_squares instead (None when
    converged), in which case `success` is False and x is not an optimum."""

    x: np.ndarray
    fun: np.ndarray
    success: bool
    status: int
    message: str
    nfev: int
    njev: int
    fallback: str | None


StepFn = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, float]]
"""(x, r) -> (dx, g, predicted): the Gauss-Newton step at an accepted iterate x with residuals r,
the gradient J^T r scaled by the Jacobian's column norms (for the gtol test) and the reduction of
the cost the linear model predicts, 0.5 |J dx|^2. Raises RankDeficientError."""


def normal_equation_step(J: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The least-squares step dx minimising |J dx + r| for a full-rank J (m, n), with the scaled
    gradient (J^T r / column norms) and the predicted reduction; raises RankDeficientError past
    MAX_SCALED_CONDITION."""
    return normal_matrix_step(J.T @ J, J.T @ r)


def normal_matrix_step(JtJ: np.ndarray, Jtr: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """`normal_equation_step` from the normal matrix J^T J (n, n) and J^T r (n,) of a Jacobian
    that need not be formed."""
    scale = np.sqrt(np.clip(np.diagonal(JtJ), 0.0, None))  # the column norms
    if not np.all(scale > 0):
        raise RankDeficientError("a parameter moves no residual")
    A = JtJ / scale[:, None] / scale[None, :]
    g = Jtr / scale
    dx = scaled_normal_step(A, g, scale)
    return dx, g, -0.5 * float(g @ (dx * scale))


def scaled_normal_step(A: np.ndarray, g: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """dx = -(A^-1 g) / scale for the normal matrix A of a column-scaled Jacobian; raises
    RankDeficientError when A is not positive definite or LAPACK's estimate of its condition
    number (1-norm) exceeds MAX_SCALED_CONDITION squared."""
    if not np.all(np.isfinite(A)):
        raise RankDeficientError("the Jacobian is not finite")
    # LAPACK directly (scipy.linalg.cho_factor and cho_solve check and convert their arguments
    # at a cost comparable to the factorisation of a 56 x 56 matrix)
    c, info = scipy.linalg.lapack.dpotrf(A, lower=False, clean=True)
    if info != 0:
        raise RankDeficientError(f"the normal matrix is not positive definite (dpotrf {info})")
    # LAPACK's estimate of the reciprocal 1-norm condition number from the Cholesky factor
    rcond, info = scipy.linalg.lapack.dpocon(c, np.linalg.norm(A, 1), uplo="U")
    if info != 0 or not rcond * MAX_SCALED_CONDITION**2 > 1.0:
        raise RankDeficientError("the scaled Jacobian is too ill-conditioned for a step")
    x, info = scipy.linalg.lapack.dpotrs(c, g, lower=False)
    if info != 0:
        raise RankDeficientError(f"the Cholesky solve failed (dpotrs {info})")
    return -x / scale


def gauss_newton(
    fun: Callable[[np.ndarray], np.ndarray],
    step: StepFn,
    x0: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    ftol: float = 1e-10,
    xtol: float = 1e-10,
    gtol: float = 1e-10,
    max_nfev: int = 100,
    max_halvings: int = 10,
) -> GaussNewtonResult:
    """Minimise 0.5 |fun(x)|^2 from x0 inside [lower, upper] by Gauss-Newton steps from `step`.

    `step` is called once at every accepted iterate, in order (callers record their cost
    history there). See the module's docstring for what makes it stop or fall back."""
    x = np.array(x0, dtype=float)
    r = fun(x)
    nfev, njev = 1, 0

    def give_up(why: str) -> GaussNewtonResult:
        return GaussNewtonResult(x, r, False, -1, why, nfev, njev, why)

    if not np.all(np.isfinite(r)):
        return give_up("the residuals are not finite at the start")
    if np.any(x < lower) or np.any(x > upper):
        return give_up("the start lies outside the bounds")
    cost = 0.5 * float(r @ r)
    while True:
        try:
            dx, g, predicted = step(x, r)
        except RankDeficientError as exc:
            return give_up(f"rank-deficient Jacobian ({exc})")
        njev += 1
        if np.max(np.abs(g), initial=0.0) < gtol:
            message = "Gauss-Newton: `gtol` termination condition is satisfied."
            return GaussNewtonResult(x, r, True, 1, message, nfev, njev, None)
        if np.any(x + dx < lower) or np.any(x + dx > upper):
            return give_up("a Gauss-Newton step reaches a bound")
        if predicted < ftol * cost:
            # converged: the linear model's decrease is below ftol of the cost, about the cost's
            # own resolution (forward kinematics solves to a tolerance, so the fk cost is known
            # to only 1e-11 to 1e-9 of itself: two solutions 1e-5 standard deviations apart
            # were seen to differ by 5e-10 in cost); x is returned as is, where its Jacobian
            # was formed
            message = "Gauss-Newton: `ftol` termination condition is satisfied."
            return GaussNewtonResult(x, r, True, 2, message, nfev, njev, None)
        alpha = 1.0
        for _ in range(max_halvings + 1):
            if nfev >= max_nfev:
                return give_up("the maximum number of function evaluations is exceeded")
            x_new = x + alpha * dx
            r_new = fun(x_new)
            nfev += 1
            cost_new = 0.5 * float(r_new @ r_new) if np.all(np.isfinite(r_new)) else np.inf
            if cost_new <= cost:
                break
            alpha *= 0.5
        else:
            return give_up("no step along the Gauss-Newton direction decreases the cost")
        reduction = cost - cost_new
        step_norm = float(np.linalg.norm(alpha * dx))
        x_norm = float(np.linalg.norm(x))
        x, r, cost = x_new, r_new, cost_new
        if reduction < ftol * cost:
            message = "Gauss-Newton: `ftol` termination condition is satisfied."
            return GaussNewtonResult(x, r, True, 2, message, nfev, njev, None)
        if step_norm < xtol * (xtol + x_norm):
            message = "Gauss-Newton: `xtol` termination condition is satisfied."
            return GaussNewtonResult(x, r, True, 3, message, nfev, njev, None)
