"""Identification with the extended device model (`calib.extension`): the 56 parameters of the
paper plus the selected extension parameters, by the output-error cost (method fk).

The residuals are eq. (4) under the extended model: the measured position minus the computed one,
and the encoder's reading minus what the model predicts it reads. The computed pose depends on the
chain parameters only; the extended measurement depends also on the computed pose's orientation
(the lower U joint's angles), so the Jacobian is
d e/d p = d e/d(L0, gamma, extension) + d e/d X_c . d X_c/d p,
with d X_c/d p by the implicit function theorem as in the paper's model and the rest exact
(`calib.extension`). The weighting, the solvers (Gauss-Newton first, least_squares when it gives
way), the row filtering and the statistics are those of `calib.identification`, over all free
parameters together; the results for the 56 go where the paper model's go and the extension's
into `ExtensionEstimate`.

With `encoder.lower_axis` free, the two layouts of the lower U joint (`calib.extension`) are
each solved by Gauss-Newton and the better converged fit is kept.

Not supported: the ik-residual method (the encoder model needs the full computed pose).
"""

from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np

from calib import identification as ident_mod
from calib.errors import IdentificationError
from calib.evaluation import Comparison
from calib.extension import (
    BOUND_WIDTH,
    EXTENSION_NAMES,
    LAYOUT_QUARTER_TURN,
    N_EXTENSION,
    NOMINAL,
    active_mask,
    device_errors,
    extension_names,
    units_of,
)
from calib.fk_jacobian import chain_derivatives, pose_derivatives
from calib.geometry import Geometry
from calib.kinematics import forward_kinematics, pose_jacobian
from calib.measurements import Measurements, SensorNoise
from calib.model import pose_error_components, pose_error_whitening
from calib.parameters import L0_INDEX, N_PARAMS, PARAMETER_NAMES, ParameterSpace, match_names
from calib.statistics import (
    Identifiability,
    analyse_jacobian,
    correlation,
    covariance_from_svd,
    error_statistics,
    standard_deviations,
)

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True, eq=False)
class ExtensionEstimate:
    """The extension parameters of an identification, over EXTENSION_NAMES: `nominal` the values
    the solve started from and held fixed ones at (`calib.extension.NOMINAL`, with the lower U
    joint's layout the data chose), `active` those of the selected groups (the others are out
    of the model), `free` the active ones not fixed; `value` identified, `std` NaN when not free
    and inf when unidentifiable;
    `identifiable` as in `IdentificationResult`; `names_all`, `covariance_all`,
    `correlation_all` over every free parameter of the solve (the free ones of the 56 first);
    `weak` the extension parameters that are unidentifiable or whose standard deviation exceeds
    their bound's half-width, or with |correlation| above 0.99 to another parameter."""

    groups: tuple[str, ...]
    names: tuple[str, ...]
    nominal: np.ndarray
    active: np.ndarray
    free: np.ndarray
    value: np.ndarray
    std: np.ndarray
    identifiable: np.ndarray
    names_all: tuple[str, ...]
    covariance_all: np.ndarray
    correlation_all: np.ndarray
    weak: tuple[str, ...]

    def correlated(self, threshold: float = 0.95) -> list[tuple[str, str, float]]:
        """Pairs (extension parameter, any free parameter, correlation) above threshold."""
        names = self.names_all
        c = self.correlation_all
        out = []
        for i, a in enumerate(names):
            if a not in EXTENSION_NAMES:
                continue
            for j, b in enumerate(names):
                if j != i and (b not in EXTENSION_NAMES or j > i) and abs(c[i, j]) > threshold:
                    out.append((a, b, float(c[i, j])))
        return sorted(out, key=lambda t: -abs(t[2]))


class ExtendedFkProblem(ident_mod._FkProblem):
    """The output-error problem of the extended model over x = [free 56, free extension]."""

    def __init__(
        self,
        space: ParameterSpace,
        m: Measurements,
        p0: np.ndarray,
        free: np.ndarray,
        q0: np.ndarray,
        qfree: np.ndarray,
        groups: tuple[str, ...],
        poses0: np.ndarray,
        W: np.ndarray,
        noise: SensorNoise,
    ) -> None:
        super().__init__(space, m, p0, free, poses0, W, noise)
        self.q0, self.qfree, self.groups = q0, qfree, groups
        self.nf = int(free.sum())

    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = self.p0.copy()
        p[self.free] = x[: self.nf]
        q = self.q0.copy()
        q[self.qfree] = x[self.nf :]
        return p, q

    def full(self, x: np.ndarray) -> np.ndarray:
        return self.split(x)[0]

    def _errors(self, g: Geometry, q: np.ndarray, poses: np.ndarray, jac: bool):
        return device_errors(
            g.L0,
            g.gamma,
            q,
            self.m,
            poses,
            self.groups,
            lvdt_range=self.space.reference.lvdt_range,
            jac=jac,
        )

    def _state(self, x: np.ndarray) -> tuple[Geometry, np.ndarray, np.ndarray] | None:
        hit = self.cache.get(x)
        if hit is not None:
            return hit  # type: ignore[return-value]
        p, q = self.split(x)
        g = self.space.to_geometry(p)
        fk = forward_kinematics(g, self.m.joints, self._guess(x))
        if not fk.all_converged:
            return None
        e = self._errors(g, q, fk.poses, False).e
        r = np.einsum("nij,nj->ni", self.W, e).ravel()
        self.poses = fk.poses
        state = (g, fk.poses, r)
        self.cache.put(x, state)
        return state

    def _jacobian(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        state = self._state(x)
        if state is None:
            raise IdentificationError("Jacobian requested at an unassemblable parameter vector")
        g, poses, r = state
        key = x.tobytes()
        if self.last_jacobian is not None and self.last_jacobian[0] == key:
            return self.last_jacobian[1], r
        p, q = self.split(x)
        jinv, dlam = chain_derivatives(self.space, p, g, poses)
        dxc = pose_derivatives(jinv, dlam, self.free)
        de = self._errors(g, q, poses, True)
        n = len(poses)
        direct = np.zeros((n, 4, N_PARAMS))
        direct[:, :, L0_INDEX : L0_INDEX + 2] = de.d_device
        dp = direct[:, :, self.free] + de.d_pose @ dxc
        J = np.concatenate([dp, de.d_extension[:, :, self.qfree]], axis=2)
        J = np.matmul(self.W, J).reshape(-1, J.shape[2])
        self.linear = (x.copy(), poses, jinv, dlam)
        self.last_jacobian = (key, J, jinv)
        return J, r

    def noise_components(
        self, x: np.ndarray, noise: SensorNoise
    ) -> tuple[np.ndarray, np.ndarray, float]:
        state = self._state(x)
        if state is None:
            raise IdentificationError("solution is unassemblable")
        g, poses, _ = state
        e = self._errors(g, self.split(x)[1], poses, False).e
        if self.last_jacobian is not None and self.last_jacobian[0] == x.tobytes():
            jinv = self.last_jacobian[2]
        else:
            jinv = np.linalg.inv(pose_jacobian(g, poses))
        return e, pose_error_components(g, self.m, jinv, noise), (e.size - x.size) / e.size


def split_fixed(
    patterns: tuple[str, ...], groups: tuple[str, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """Masks of the fixed parameters (56,) and fixed extension parameters (N_EXTENSION,) from name
    patterns over both; a pattern that selects nothing raises InputError."""
    ext = extension_names(groups)
    names = PARAMETER_NAMES + ext
    mask = match_names(patterns, names)
    qfixed = np.ones(N_EXTENSION, dtype=bool)  # inactive ones are out of the model
    for i, n in enumerate(ext):
        qfixed[EXTENSION_NAMES.index(n)] = mask[len(PARAMETER_NAMES) + i]
    return mask[: len(PARAMETER_NAMES)], qfixed


def identify_extended(
    nominal: Geometry, m: Measurements, opt: ident_mod.IdentifyOptions
) -> ident_mod.IdentificationResult:
    """`calib.identification.identify` with the extended model of `opt.extension` (method fk)."""
    if opt.method != "fk":
        raise IdentificationError("a model extension needs the fk method")
    groups = opt.extension
    t0 = time.perf_counter()
    n_input = len(m)
    finite = m.finite()
    rows = np.flatnonzero(finite)
    mu = m.subset(rows)
    space = ParameterSpace(nominal)
    p0 = space.to_vector(nominal)
    fixed56, qfixed = split_fixed(opt.fixed, groups)
    free = ~fixed56
    qfree = ~qfixed
    active = active_mask(groups)
    q0 = NOMINAL.copy()
    nf, nq = int(free.sum()), int(qfree.sum())
    if nf + nq == 0:
        raise IdentificationError("every parameter is fixed: nothing to identify")
    lower, upper = space.default_bounds(p0)
    if opt.lower is not None:
        lower = np.asarray(opt.lower, dtype=float)
    if opt.upper is not None:
        upper = np.asarray(opt.upper, dtype=float)
    qw = np.array([BOUND_WIDTH[units_of(n)] for n in EXTENSION_NAMES])
    guess = ident_mod._start_poses(nominal, mu)
    ident_mod._check_reachable(nominal, mu, guess)
    plausible = ident_mod._within_stroke(nominal, mu.joints)
    fk0 = forward_kinematics(nominal, mu.joints, guess)
    ok = fk0.converged & plausible
    poses0 = fk0.poses[ok]
    n_unassemblable = int(np.sum(~ok))
    if 4 * int(np.sum(ok)) <= nf + nq:
        left_out = ident_mod._left_out(
            "fk", n_input, ~finite, ~plausible, ~fk0.converged & ~fk0.branch_jump, fk0.branch_jump
        )
        ident_mod._check_count(int(np.sum(ok)), 4, nf + nq, left_out)
    rows, mu = rows[ok], mu.subset(ok)

    def make(qs: np.ndarray) -> tuple[ExtendedFkProblem, np.ndarray, np.ndarray, np.ndarray]:
        jinv = np.linalg.inv(pose_jacobian(space.reference, poses0))
        W = pose_error_whitening(space.reference, mu, jinv, opt.noise)
        problem = ExtendedFkProblem(space, mu, p0, free, qs, qfree, groups, poses0, W, opt.noise)
        x0 = np.concatenate([p0[free], qs[qfree]])
        lo = np.concatenate([lower[free], (qs - qw)[qfree]])
        hi = np.concatenate([upper[free], (qs + qw)[qfree]])
        return problem, x0, lo, hi

    k = EXTENSION_NAMES.index("encoder.lower_axis")
    layouts = [q0]
    if qfree[k]:  # the lower U joint's layout is chosen by the data: both are solved
        other = q0.copy()
        other[k] = LAYOUT_QUARTER_TURN
        layouts.append(other)
    # with two layouts, each is tried by Gauss-Newton alone (the wrong one rarely converges: it
    # is not worth the fallback's time) and the better converged fit kept; should neither
    # converge, the nominal layout is solved with the fallback
    tried = [
        (_solve(opt, lambda qs=qs: make(qs), fallback=len(layouts) == 1), qs) for qs in layouts
    ]
    solved = [(r, qs) for r, qs in tried if r is not None]
    if not solved:
        solved = [(_solve(opt, lambda: make(q0)), q0)]
    (problem, sol), q0 = min(solved, key=lambda t: float(t[0][1].fun @ t[0][1].fun))
    if len(layouts) > 1:
        log.info(
            "lower U joint's layout: %s (pin 3 %.0f deg from the link's y)",
            "yokes in phase" if q0[k] == NOMINAL[k] else "a quarter turn apart",
            np.degrees(q0[k]),
        )
    history = list(problem.history)
    final_cost = 0.5 * float(sol.fun @ sol.fun)
    if not history or history[-1] != final_cost:
        history.append(final_cost)
    p_hat, q_hat = problem.split(sol.x)
    identified = space.to_geometry(p_hat)
    Jp = problem.parameter_jacobian(sol.x)
    ext_free = tuple(n for n, f in zip(EXTENSION_NAMES, qfree, strict=True) if f)
    names_free = tuple(n for n, f in zip(PARAMETER_NAMES, free, strict=True) if f) + ext_free
    ident, scale, vt = analyse_jacobian(Jp, names_free)
    dof = sol.fun.size - sol.x.size
    sigma2 = float(sol.fun @ sol.fun) / max(dof, 1)
    cov_all = covariance_from_svd(Jp, scale, vt, ident.singular_values, sigma2, ident.rank)
    corr_all = correlation(cov_all)
    std_all = standard_deviations(cov_all)
    cov = np.full((N_PARAMS, N_PARAMS), np.nan)
    cov[np.ix_(free, free)] = cov_all[:nf, :nf]
    std = np.full(N_PARAMS, np.nan)
    std[free] = std_all[:nf]
    identifiable = np.zeros(N_PARAMS, dtype=bool)
    identifiable[free] = ident.identifiable[:nf]
    q_std = np.full(N_EXTENSION, np.nan)
    q_std[qfree] = std_all[nf:]
    q_ident = np.zeros(N_EXTENSION, dtype=bool)
    q_ident[qfree] = ident.identifiable[nf:]
    estimate = ExtensionEstimate(
        groups=groups,
        names=EXTENSION_NAMES,
        nominal=q0,
        active=active,
        free=qfree,
        value=q_hat,
        std=q_std,
        identifiable=q_ident,
        names_all=names_free,
        covariance_all=cov_all,
        correlation_all=corr_all,
        weak=_weak(names_free, nf, std_all, ident, corr_all, qw[qfree]),
    )
    if ident.unidentifiable:
        log.info("not identifiable from these postures: %s", ", ".join(ident.unidentifiable))
    elapsed = time.perf_counter() - t0
    log.info(
        "identified %d + %d parameters (extension %s) from %d postures in %.3f s (%s)",
        nf,
        nq,
        ",".join(groups),
        len(mu),
        elapsed,
        sol.message,
    )
    return ident_mod.IdentificationResult(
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
        correlation=correlation(cov[np.ix_(free, free)]) if nf else np.zeros((0, 0)),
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
        extension=estimate,
    )


def _weak(
    names: tuple[str, ...],
    nf: int,
    std: np.ndarray,
    ident: Identifiability,
    corr: np.ndarray,
    width: np.ndarray,
) -> tuple[str, ...]:
    out = []
    for k in range(nf, len(names)):
        c = np.abs(np.nan_to_num(corr[k], nan=0.0))
        c[k] = 0.0
        if not ident.identifiable[k] or not std[k] < width[k - nf] or c.max(initial=0.0) > 0.99:
            out.append(names[k])
    return tuple(out)


def _solve(opt: ident_mod.IdentifyOptions, make, fallback: bool = True):
    """Gauss-Newton first (solver auto, linear loss), else least_squares from a fresh problem
    (`calib.identification.solve`); None when Gauss-Newton gives way and `fallback` is False."""
    return ident_mod.solve(opt, lambda: (*make(), "exact"), fallback=fallback)


def extended_pose_errors(
    g: Geometry,
    q: np.ndarray,
    groups: tuple[str, ...],
    m: Measurements,
    lvdt_range: float | None = None,
) -> np.ndarray:
    """Pose errors (N, 4) of m under the extended model (geometry g, extension vector q; the
    LVDT's range of the nominal geometry, default g's), NaN where forward kinematics fails."""
    lvdt_range = g.lvdt_range if lvdt_range is None else lvdt_range
    guess = m.pose_cmd if m.pose_cmd is not None else np.tile([0, 0, g.L0, 0, 0, 0], (len(m), 1))
    fk = forward_kinematics(g, m.joints, guess)
    e = np.full((len(m), 4), np.nan)
    ok = fk.converged
    if np.any(ok):
        sub = m.subset(ok)
        e[ok] = device_errors(
            g.L0, g.gamma, q, sub, fk.poses[ok], groups, lvdt_range=lvdt_range, jac=False
        ).e
    return e


def extended_compare(
    before: Geometry, after: Geometry, estimate: ExtensionEstimate, m: Measurements
) -> Comparison:
    """Table I figures of m under the extended model: `before` with the extension at its nominal
    (0), `after` with the identified extension (rows where FK fails for either are left out)."""
    eb = extended_pose_errors(before, estimate.nominal, estimate.groups, m)
    ea = extended_pose_errors(after, estimate.value, estimate.groups, m, before.lvdt_range)
    ok = np.all(np.isfinite(eb), axis=1) & np.all(np.isfinite(ea), axis=1)
    return Comparison(
        error_statistics(eb[ok]), error_statistics(ea[ok]), eb[ok], ea[ok], int(np.sum(~ok))
    )
