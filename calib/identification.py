"""Identification of the 54 + 2 geometric parameters from measured postures.

Two methods reach the same optimum on consistent data:

- `fk` (default, the paper's): output-error cost of eq. (4), residuals [x, y, z, phi] measured
  minus computed by forward kinematics, generalised-least-squares weighted by the sensors' noise
  (device noise plus slider noise carried through FK), Jacobian analytic by the implicit function
  theorem.
- `ik-residual`: inverse-kinematic residuals lambda(X) - lambda_measured with the unmeasured psi,
  theta of every posture as nuisance unknowns, a sparse Jacobian, no forward kinematics at all.

With the linear loss both are solved by Gauss-Newton first (`calib.gauss_newton`; ik-residual
with the nuisance tilts eliminated posture by posture, `calib.variable_projection`, linear in the
number of postures), which gives way to least_squares when a bound becomes active, the Jacobian
is rank-deficient or no step decreases the cost. Robust losses, and that fallback, use
`scipy.optimize.least_squares` with bounds as lsqnonlin (dogbox by default: on this
problem it needs about a third of the iterations of trust-region-reflective). A trial
step that makes a posture unassemblable returns non-finite residuals, which the solver rejects by
shrinking its trust region. The cost is recorded at every accepted iterate (the paper's Fig. 4).

Not modelled: joint-level errors beyond the 56 geometric parameters (backlash, encoder scale),
outliers other than through the optional robust loss.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares

from calib.errors import GeometryError, IdentificationError
from calib.extension import GROUPS
from calib.fk_jacobian import chain_derivatives, linear_pose_change, weighted_fk_jacobian
from calib.gauss_newton import gauss_newton, normal_equation_step
from calib.geometry import Geometry
from calib.kinematics import chain_terms, forward_kinematics, inverse_kinematics, pose_jacobian
from calib.measurements import Measurements, SensorNoise
from calib.model import (
    POSE4,
    ik_parameter_jacobian,
    ik_residual_components,
    measured_device_jacobian,
    measured_pose4,
    pose_error_components,
    pose_error_whitening,
    weighted_ik_jacobian,
    whitening,
)
from calib.parameters import PARAMETER_NAMES, ParameterSpace, match_names
from calib.rotation import wrap_angle
from calib.statistics import (
    Identifiability,
    analyse_jacobian,
    correlation,
    covariance_from_svd,
    standard_deviations,
)
from calib.variable_projection import eliminated_step
from calib.workspace import unreachable_reason

if TYPE_CHECKING:
    from calib.extension_identify import ExtensionEstimate

log = logging.getLogger(__name__)

METHODS = ("fk", "ik-residual")
LOSSES = ("linear", "soft_l1", "huber", "cauchy", "arctan")
SOLVERS = ("auto", "dogbox", "trf")
"""`auto`: Gauss-Newton (`calib.gauss_newton`) for the linear loss, falling back to dogbox when
a bound is reached, the Jacobian is rank-deficient or no step decreases the cost; dogbox for the
robust losses. `dogbox`, `trf`: scipy's least_squares with that method throughout."""


@dataclasses.dataclass(frozen=True)
class IdentifyOptions:
    """How to identify. `fixed` holds name patterns kept at their nominal values; `lower`, `upper`
    (56,) replace the default bounds; `f_scale` is in units of the weighted (whitened) residual."""

    method: str = "fk"
    fixed: tuple[str, ...] = ()
    loss: str = "linear"
    f_scale: float = 3.0
    noise: SensorNoise = dataclasses.field(default_factory=SensorNoise)
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None
    solver: str = "auto"
    max_nfev: int = 100
    ftol: float = 1e-10
    xtol: float = 1e-10
    gtol: float = 1e-10
    extension: tuple[str, ...] = ()
    """Groups of `calib.extension.GROUPS` added to the paper's model (fk only); () the paper's."""

    def __post_init__(self) -> None:
        if not set(self.extension) <= set(GROUPS):
            raise ValueError(f"extension must name groups of {tuple(GROUPS)}, got {self.extension}")
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        if self.loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {self.loss!r}")


@dataclasses.dataclass(frozen=True, eq=False)
class IdentificationResult:
    """Outcome of `identify`. Vectors are over all 56 parameters in PARAMETER_NAMES order; `std`
    is NaN for fixed parameters and inf for free ones that the data cannot identify
    (`identifiable` False: a significant loading on the Jacobian's null space, see
    `calib.statistics.Identifiability`; their covariances are NaN); `identifiable` is True for
    the free parameters that are identified; `correlation` is over the free ones (`free` mask,
    NaN rows for the unidentifiable); `noise` is the
    sensor noise the solve was weighted by; `sigma2` the a-posteriori variance factor of the
    weighted residuals; `residual_ratio` the RMS of each residual component over the RMS its noise
    model predicts (x, y, z, phi for fk; the six sliders for ik-residual): values far from 1 say
    the assumed noise of that sensor is off; `extension` the extension parameters'
    estimates (`calib.extension_identify.ExtensionEstimate`) when the model was extended."""

    method: str
    nominal: Geometry
    identified: Geometry
    names: tuple[str, ...]
    p_nominal: np.ndarray
    p_identified: np.ndarray
    free: np.ndarray
    std: np.ndarray
    identifiable: np.ndarray
    covariance: np.ndarray
    correlation: np.ndarray
    identifiability: Identifiability
    cost_history: tuple[float, ...]
    sigma2: float
    noise: SensorNoise
    residual_ratio: np.ndarray
    n_input: int
    n_nonfinite: int
    n_unassemblable: int
    n_used: int
    used_rows: np.ndarray
    success: bool
    message: str
    n_iterations: int
    nfev: int
    elapsed_s: float
    extension: ExtensionEstimate | None = None

    def strongly_correlated(self, threshold: float = 0.95) -> list[tuple[str, str, float]]:
        """Pairs of free parameters whose |correlation| exceeds threshold, strongest first."""
        names = [n for n, f in zip(self.names, self.free, strict=True) if f]
        c = self.correlation
        iu = np.triu_indices(len(names), 1)
        sel = np.abs(c[iu]) > threshold
        pairs = [
            (names[i], names[j], float(c[i, j]))
            for i, j in zip(iu[0][sel], iu[1][sel], strict=True)
        ]
        return sorted(pairs, key=lambda t: -abs(t[2]))


class _Evaluations:
    """A small cache of the last evaluations, keyed by the solver's parameter vector."""

    def __init__(self, size: int = 4) -> None:
        self.size = size
        self.items: dict[bytes, object] = {}

    def put(self, x: np.ndarray, value: object) -> None:
        self.items[x.tobytes()] = value
        while len(self.items) > self.size:
            self.items.pop(next(iter(self.items)))

    def get(self, x: np.ndarray) -> object | None:
        return self.items.get(x.tobytes())


class _FkProblem:
    """Residuals and Jacobian of the output-error (eq. 4) cost over the free parameters."""

    def __init__(
        self,
        space: ParameterSpace,
        m: Measurements,
        p0: np.ndarray,
        free: np.ndarray,
        poses0: np.ndarray,
        W: np.ndarray,
        noise: SensorNoise,
    ) -> None:
        self.space, self.m, self.p0, self.free, self.W = space, m, p0, free, W
        self.noise = noise
        self.poses = poses0
        self.cache = _Evaluations()
        self.history: list[float] = []
        self.linear: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self.last_jacobian: tuple[bytes, np.ndarray, np.ndarray] | None = None

    def _guess(self, x: np.ndarray) -> np.ndarray:
        """FK starting poses for x: the last Jacobian point's solution moved along dX/dp (x's
        leading entries are the free geometric parameters; any after them, as the extended
        model's, do not move the computed pose)."""
        if self.linear is None:
            return self.poses
        x_j, poses_j, jinv, dlam = self.linear
        dp = np.zeros(self.p0.size)
        dp[self.free] = (x - x_j)[: int(self.free.sum())]
        delta = linear_pose_change(jinv, dlam, dp)
        limit = np.array([0.01, 0.01, 0.01, 0.02, 0.02, 0.02])
        scale = np.maximum(np.max(np.abs(delta) / limit, axis=1), 1.0)
        return poses_j + delta / scale[:, None]

    def full(self, x: np.ndarray) -> np.ndarray:
        p = self.p0.copy()
        p[self.free] = x
        return p

    def _state(self, x: np.ndarray) -> tuple[Geometry, np.ndarray, np.ndarray] | None:
        hit = self.cache.get(x)
        if hit is not None:
            return hit  # type: ignore[return-value]
        g = self.space.to_geometry(self.full(x))
        fk = forward_kinematics(g, self.m.joints, self._guess(x))
        if not fk.all_converged:
            log.debug("trial step rejected: %d postures unassemblable", int(np.sum(~fk.converged)))
            return None
        e = measured_pose4(g, self.m) - fk.poses[:, POSE4]
        e[:, 3] = wrap_angle(e[:, 3])
        r = np.einsum("nij,nj->ni", self.W, e).ravel()
        self.poses = fk.poses
        state = (g, fk.poses, r)
        self.cache.put(x, state)
        return state

    def fun(self, x: np.ndarray) -> np.ndarray:
        state = self._state(x)
        if state is None:
            return np.full(4 * len(self.m), np.nan)
        return state[2]

    def jac(self, x: np.ndarray) -> np.ndarray:
        """The solver's Jacobian; each call marks an accepted iterate, whose cost is recorded."""
        J, r = self._jacobian(x)
        self.history.append(0.5 * float(r @ r))
        return J

    def _jacobian(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        state = self._state(x)
        if state is None:  # cannot happen at an accepted point; keep the solver honest anyway
            raise IdentificationError("Jacobian requested at an unassemblable parameter vector")
        g, poses, r = state
        key = x.tobytes()
        if self.last_jacobian is not None and self.last_jacobian[0] == key:
            return self.last_jacobian[1], r
        jinv, dlam = chain_derivatives(self.space, self.full(x), g, poses)
        self.linear = (x.copy(), poses, jinv, dlam)
        J = weighted_fk_jacobian(self.W, jinv, dlam, measured_device_jacobian(g, self.m), self.free)
        self.last_jacobian = (key, J, jinv)  # for the statistics at the solution
        return J, r

    def gauss_newton_step(
        self, x: np.ndarray, r: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """The Gauss-Newton step at an accepted iterate (its cost recorded, as by `jac`)."""
        return normal_equation_step(self.jac(x), r)

    def parameter_jacobian(self, x: np.ndarray) -> np.ndarray:
        return self._jacobian(x)[0]

    def noise_components(
        self, x: np.ndarray, noise: SensorNoise
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """Raw pose errors (N, 4) at x, their covariance components, the fit's dof fraction."""
        state = self._state(x)
        if state is None:
            raise IdentificationError("solution is unassemblable")
        g, poses, _ = state
        e = measured_pose4(g, self.m) - poses[:, POSE4]
        e[:, 3] = wrap_angle(e[:, 3])
        if self.last_jacobian is not None and self.last_jacobian[0] == x.tobytes():
            jinv = self.last_jacobian[2]
        else:
            jinv = np.linalg.inv(pose_jacobian(g, poses))
        m_eq = e.size
        return e, pose_error_components(g, self.m, jinv, noise), (m_eq - x.size) / m_eq

    def residual_ratio(self, x: np.ndarray) -> np.ndarray:
        e, comps, dof = self.noise_components(x, self.noise)
        predicted = np.einsum("knii->i", comps) / len(self.m)
        return np.sqrt(np.mean(e**2, axis=0) / predicted / dof)


class _IkProblem:
    """Inverse-kinematic residuals with psi, theta of each posture as nuisance unknowns."""

    def __init__(
        self,
        space: ParameterSpace,
        m: Measurements,
        p0: np.ndarray,
        free: np.ndarray,
        W: np.ndarray,
        dense: bool,
        noise: SensorNoise,
    ) -> None:
        self.space, self.m, self.p0, self.free, self.W = space, m, p0, free, W
        self.noise = noise
        self.nf = int(free.sum())
        self.n = len(m)
        self.dense = dense
        self.history: list[float] = []
        n6 = 6 * self.n
        self.rows_p = np.repeat(np.arange(n6), self.nf)
        self.cols_p = np.tile(np.arange(self.nf), n6)
        self.rows_q = np.arange(n6)
        self.cols_q = np.repeat(np.arange(self.n), 6)

    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = self.p0.copy()
        p[self.free] = x[: self.nf]
        return p, x[self.nf :].reshape(2, self.n)

    def poses(self, g: Geometry, tilt: np.ndarray) -> np.ndarray:
        pos = measured_pose4(g, self.m)
        return np.column_stack([pos[:, :3], tilt[0], tilt[1], self.m.phi])

    def fun(self, x: np.ndarray) -> np.ndarray:
        p, tilt = self.split(x)
        g = self.space.to_geometry(p)
        lam = inverse_kinematics(g, self.poses(g, tilt))
        return np.einsum("nij,nj->ni", self.W, lam - self.m.joints).ravel()

    def blocks(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Weighted residuals (N, 6), parameter block (N, 6, nf) and nuisance block (N, 6, 2)."""
        p, tilt = self.split(x)
        g = self.space.to_geometry(p)
        poses = self.poses(g, tilt)
        t = chain_terms(g, poses)
        jx = pose_jacobian(g, poses, t)
        block = ik_parameter_jacobian(self.space, p, g, poses, t)
        jp = weighted_ik_jacobian(self.W, block, jx[:, :, :3], measured_device_jacobian(g, self.m))
        if not self.free.all():
            jp = jp[:, :, self.free]
        jq = self.W @ jx[:, :, 3:5]
        r = np.einsum("nij,nj->ni", self.W, t.lam - self.m.joints)
        return r, jp, jq

    def jac(self, x: np.ndarray) -> np.ndarray | sp.csr_matrix:
        r, jp, jq = self.blocks(x)
        self.history.append(0.5 * float(np.sum(r * r)))
        data = np.concatenate([jp.ravel(), jq[:, :, 0].ravel(), jq[:, :, 1].ravel()])
        rows = np.concatenate([self.rows_p, self.rows_q, self.rows_q])
        cols = np.concatenate([self.cols_p, self.nf + self.cols_q, self.nf + self.n + self.cols_q])
        J = sp.csr_matrix((data, (rows, cols)), shape=(6 * self.n, self.nf + 2 * self.n))
        return J.toarray() if self.dense else J

    def gauss_newton_step(
        self, x: np.ndarray, r: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """The Gauss-Newton step at an accepted iterate with the tilts eliminated posture by
        posture (`calib.variable_projection`); its cost recorded, as by `jac`."""
        rw, jp, jq = self.blocks(x)
        self.history.append(0.5 * float(np.sum(rw * rw)))
        dp, dq, g, predicted = eliminated_step(rw, jp, jq)
        return np.concatenate([dp, dq[:, 0], dq[:, 1]]), g, predicted

    def noise_components(
        self, x: np.ndarray, noise: SensorNoise
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """Raw IK residuals (N, 6) at x, their covariance components, the fit's dof fraction."""
        p, tilt = self.split(x)
        g = self.space.to_geometry(p)
        poses = self.poses(g, tilt)
        r = inverse_kinematics(g, poses) - self.m.joints
        return r, ik_residual_components(g, self.m, poses, noise), (r.size - x.size) / r.size

    def residual_ratio(self, x: np.ndarray) -> np.ndarray:
        r, comps, dof = self.noise_components(x, self.noise)
        predicted = np.einsum("knii->i", comps) / len(self.m)
        return np.sqrt(np.mean(r**2, axis=0) / predicted / dof)

    def parameter_jacobian(self, x: np.ndarray) -> np.ndarray:
        """Parameter columns with the nuisance unknowns projected out, posture by posture."""
        _, jp, jq = self.blocks(x)
        q, _ = np.linalg.qr(jq)  # (N, 6, 2)
        return (jp - q @ (q.transpose(0, 2, 1) @ jp)).reshape(-1, self.nf)


def _start_poses(nominal: Geometry, m: Measurements) -> np.ndarray:
    """Starting guesses: the commanded poses, or the reference posture where none were recorded."""
    if m.pose_cmd is not None:
        return m.pose_cmd
    return np.tile([0.0, 0.0, nominal.L0, 0.0, 0.0, 0.0], (len(m), 1))


def identify(
    nominal: Geometry, m: Measurements, options: IdentifyOptions | None = None
) -> IdentificationResult:
    """Identify the geometry from measurements `m`, starting from `nominal`.

    Rows with any non-finite reading are left out and counted (`n_nonfinite`), and so are rows
    that cannot be assembled for the nominal geometry or whose slider readings lie more than
    1 cm outside the stroke (`n_unassemblable`). Raises GeometryError (naming the nominal's
    source) when the nominal geometry reaches none of the postures at the poses the device
    measured (some chain does not close, or a slider would lie more than 1 cm outside its
    stroke, at every one of them: a nominal too far from the robot to start from), and
    IdentificationError when fewer equations remain than free parameters.
    """
    opt = options or IdentifyOptions()
    if opt.extension:
        from calib.extension_identify import identify_extended

        return identify_extended(nominal, m, opt)
    t0 = time.perf_counter()
    n_input = len(m)
    finite = m.finite()
    rows = np.flatnonzero(finite)
    mu = m.subset(rows)
    space = ParameterSpace(nominal)
    p0 = space.to_vector(nominal)
    free = ~match_names(opt.fixed)
    nf = int(free.sum())
    if nf == 0:
        raise IdentificationError("every parameter is fixed: nothing to identify")
    lower, upper = space.default_bounds(p0)
    if opt.lower is not None:
        lower = np.asarray(opt.lower, dtype=float)
    if opt.upper is not None:
        upper = np.asarray(opt.upper, dtype=float)
    guess = _start_poses(nominal, mu)
    _check_reachable(nominal, mu, guess)

    plausible = _within_stroke(nominal, mu.joints)
    if opt.method == "fk":
        fk0 = forward_kinematics(nominal, mu.joints, guess)
        assembled = fk0.converged
        poses0 = fk0.poses[assembled & plausible]
        jumped = fk0.branch_jump
    else:
        tilt0 = np.column_stack([measured_pose4(nominal, mu)[:, :3], guess[:, 3:5], mu.phi])
        assembled = np.all(np.isfinite(inverse_kinematics(nominal, tilt0)), axis=1)
        poses0 = tilt0[assembled & plausible]
        jumped = np.zeros(len(mu), dtype=bool)
    ok = assembled & plausible
    n_unassemblable = int(np.sum(~ok))
    if 4 * int(np.sum(ok)) <= nf:
        left_out = _left_out(opt.method, n_input, ~finite, ~plausible, ~assembled & ~jumped, jumped)
        _check_count(int(np.sum(ok)), 4, nf, left_out)
    rows, mu = rows[ok], mu.subset(ok)

    problem, sol = _solve(opt, space, mu, p0, free, poses0, opt.noise, lower, upper)
    history = list(problem.history)
    final_cost = 0.5 * float(sol.fun @ sol.fun)
    if not history or history[-1] != final_cost:
        history.append(final_cost)
    p_hat = p0.copy()
    p_hat[free] = sol.x[:nf]
    identified = space.to_geometry(p_hat)
    Jp = problem.parameter_jacobian(sol.x)
    names_free = tuple(n for n, f in zip(PARAMETER_NAMES, free, strict=True) if f)
    ident, scale, vt = analyse_jacobian(Jp, names_free)
    dof = sol.fun.size - sol.x.size
    sigma2 = float(sol.fun @ sol.fun) / max(dof, 1)
    cov_free = covariance_from_svd(Jp, scale, vt, ident.singular_values, sigma2, ident.rank)
    cov = np.full((len(PARAMETER_NAMES), len(PARAMETER_NAMES)), np.nan)
    cov[np.ix_(free, free)] = cov_free
    std = np.full(len(PARAMETER_NAMES), np.nan)
    std[free] = standard_deviations(cov_free)
    identifiable = np.zeros(len(PARAMETER_NAMES), dtype=bool)
    identifiable[free] = ident.identifiable
    if ident.unidentifiable:
        log.info(
            "%d parameters are not identifiable from these postures: %s",
            len(ident.unidentifiable),
            ", ".join(ident.unidentifiable),
        )
    elapsed = time.perf_counter() - t0
    log.info(
        "identified %d parameters from %d postures in %.3f s (%s)",
        nf,
        len(mu),
        elapsed,
        sol.message,
    )
    return IdentificationResult(
        method=opt.method,
        nominal=nominal,
        identified=identified,
        names=PARAMETER_NAMES,
        p_nominal=p0,
        p_identified=p_hat,
        free=free,
        std=std,
        identifiable=identifiable,
        covariance=cov,
        correlation=correlation(cov_free),
        identifiability=ident,
        cost_history=tuple(history),
        sigma2=sigma2,
        noise=opt.noise,
        residual_ratio=problem.residual_ratio(sol.x),
        n_input=n_input,
        n_nonfinite=int(np.sum(~finite)),
        n_unassemblable=n_unassemblable,
        n_used=len(mu),
        used_rows=rows,
        success=bool(sol.success),
        message=str(sol.message),
        n_iterations=len(problem.history),
        nfev=int(sol.nfev),
        elapsed_s=elapsed,
    )


def _solve(
    opt: IdentifyOptions,
    space: ParameterSpace,
    m: Measurements,
    p0: np.ndarray,
    free: np.ndarray,
    poses0: np.ndarray,
    noise: SensorNoise,
    lower: np.ndarray,
    upper: np.ndarray,
):
    """One weighted solve from the nominal (see `solve`)."""
    return solve(opt, lambda: _problem(opt, space, m, p0, free, poses0, noise, lower, upper))


def solve(opt: IdentifyOptions, make: Any, *, fallback: bool = True) -> Any:
    """Solve the problem `make()` builds - (problem, start, lower, upper, least_squares'
    tr_solver) - and return the problem (with its cost history) and the solver's result. With
    solver `auto` and the linear loss, Gauss-Newton first; should it give way (see
    `calib.gauss_newton`), a fresh problem is solved by least_squares from the start, or, with
    `fallback` False, None is returned."""
    problem, x0, lo, hi, tr_solver = make()
    if opt.solver == "auto" and opt.loss == "linear":
        fast = gauss_newton(
            problem.fun,
            problem.gauss_newton_step,
            np.clip(x0, lo, hi),
            lo,
            hi,
            ftol=opt.ftol,
            xtol=opt.xtol,
            gtol=opt.gtol,
            max_nfev=opt.max_nfev,
        )
        if fast.fallback is None:
            return problem, fast
        if not fallback:
            log.info("Gauss-Newton gave way (%s): this layout is not kept", fast.fallback)
            return None
        log.info("Gauss-Newton gives way to least_squares: %s", fast.fallback)
        problem, x0, lo, hi, tr_solver = make()
    sol = least_squares(
        problem.fun,
        np.clip(x0, lo, hi),
        jac=problem.jac,
        bounds=(lo, hi),
        method="dogbox" if opt.solver == "auto" else opt.solver,
        x_scale="jac",
        loss=opt.loss,
        f_scale=opt.f_scale,
        max_nfev=opt.max_nfev,
        ftol=opt.ftol,
        xtol=opt.xtol,
        gtol=opt.gtol,
        tr_solver=tr_solver,
        # lsmr's default 1e-6 tolerances give Gauss-Newton steps too rough for this conditioning
        **({"tr_options": {"atol": 1e-10, "btol": 1e-10}} if tr_solver == "lsmr" else {}),
    )
    return problem, sol


def _problem(
    opt: IdentifyOptions,
    space: ParameterSpace,
    m: Measurements,
    p0: np.ndarray,
    free: np.ndarray,
    poses0: np.ndarray,
    noise: SensorNoise,
    lower: np.ndarray,
    upper: np.ndarray,
) -> tuple[_FkProblem | _IkProblem, np.ndarray, np.ndarray, np.ndarray, str]:
    """The weighted problem of the method, its start, bounds and least_squares' tr_solver."""
    nf = int(free.sum())
    problem: _FkProblem | _IkProblem
    if opt.method == "fk":
        jinv = np.linalg.inv(pose_jacobian(space.reference, poses0))
        W = pose_error_whitening(space.reference, m, jinv, noise)
        problem = _FkProblem(space, m, p0, free, poses0, W, noise)
        x0, lo, hi = p0[free], lower[free], upper[free]
        tr_solver = "exact"
    else:
        cov = ik_residual_components(space.reference, m, poses0, noise).sum(axis=0)
        dense = 6 * len(m) * (nf + 2 * len(m)) <= 4_000_000
        problem = _IkProblem(space, m, p0, free, whitening(cov), dense, noise)
        x0 = np.concatenate([p0[free], poses0[:, 3], poses0[:, 4]])
        lo = np.concatenate([lower[free], np.full(2 * len(m), -np.inf)])
        hi = np.concatenate([upper[free], np.full(2 * len(m), np.inf)])
        tr_solver = "exact" if dense else "lsmr"
    return problem, x0, lo, hi, tr_solver


STROKE_TOLERANCE = 0.01  # m: a reading this far outside a slider's stroke cannot be real


def _check_reachable(nominal: Geometry, m: Measurements, guess: np.ndarray) -> None:
    """Raise GeometryError if the nominal reaches none of the measured poses (the device's
    position and phi, the guess's tilts): no chain set closes within the strokes (with
    STROKE_TOLERANCE) at any of them. Uses the device readings only, not the sliders."""
    if len(m) == 0:
        return
    poses = np.column_stack([measured_pose4(nominal, m)[:, :3], guess[:, 3:5], m.phi])
    lam = inverse_kinematics(nominal, poses)
    with np.errstate(invalid="ignore"):
        reached = np.all(np.isfinite(lam), axis=1) & _within_stroke(nominal, lam)
    if not reached.any():
        why = unreachable_reason(nominal, poses, stroke_margin=-STROKE_TOLERANCE)
        raise GeometryError(
            nominal.source,
            "mechanism",
            f"no posture of the run is reachable with this geometry: at the {len(m)} poses the "
            f"device measured, {why}",
        )


def _within_stroke(g: Geometry, joints: np.ndarray) -> np.ndarray:
    """Rows (N,) whose slider readings lie inside the strokes (NaN limits count as open)."""
    lo = np.where(np.isfinite(g.stroke[:, 0]), g.stroke[:, 0] - STROKE_TOLERANCE, -np.inf)
    hi = np.where(np.isfinite(g.stroke[:, 1]), g.stroke[:, 1] + STROKE_TOLERANCE, np.inf)
    return np.all((joints >= lo) & (joints <= hi), axis=1)


def _left_out(
    method: str,
    n_input: int,
    nonfinite: np.ndarray,
    outside: np.ndarray,
    unassembled: np.ndarray,
    jumped: np.ndarray,
) -> str:
    """Why postures were left out, in the user's terms (each posture counted once, first reason
    first; the last three masks are over the finite rows)."""
    counts = [
        (int(np.sum(nonfinite)), "with a reading that is not a finite number"),
        (int(np.sum(outside)), "with a slider reading more than 1 cm outside its stroke"),
    ]
    rest = ~outside
    if method == "fk":
        counts += [
            (
                int(np.sum(unassembled & rest)),
                "whose slider readings the nominal geometry cannot assemble near the commanded "
                "pose (forward kinematics found no solution)",
            ),
            (
                int(np.sum(jumped & rest)),
                "that the nominal geometry assembles only in another assembly mode than the "
                "commanded pose's, or far from it",
            ),
        ]
    else:
        counts.append(
            (
                int(np.sum(unassembled & rest)),
                "at whose measured position some chain of the nominal geometry cannot close",
            )
        )
    said = "; ".join(f"{k} {why}" for k, why in counts if k)
    return f"of {n_input} postures: {said}" if said else f"of {n_input} postures"


def _check_count(n: int, per_posture: int, nf: int, left_out: str = "") -> None:
    if per_posture * n <= nf:
        why = f" ({left_out})" if left_out else ""
        raise IdentificationError(
            f"{n} usable postures give {per_posture * n} equations for {nf} free parameters: "
            f"at least {nf // per_posture + 1} postures are needed{why}"
        )
