"""Statistics of identification: error tables (the paper's Table I), covariance, identifiability."""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import stats

COMPONENTS = ("x", "y", "z", "phi")


@dataclasses.dataclass(frozen=True)
class ErrorStats:
    """RMS, mean and Student-t interval of the mean, per component x, y, z (m), phi (rad)."""

    n: int
    rms: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    ci_low: np.ndarray
    ci_high: np.ndarray


def error_statistics(errors: np.ndarray, confidence: float = 0.95) -> ErrorStats:
    """Table I figures of pose errors (N, 4): mean +/- s t / sqrt(N), eq. (5) of the paper."""
    e = np.asarray(errors, dtype=float)
    n = e.shape[0]
    if n < 2:
        nan = np.full(4, np.nan)
        return ErrorStats(n, nan, nan, nan, nan, nan)
    mean = e.mean(axis=0)
    std = e.std(axis=0, ddof=1)
    rms = np.sqrt(np.mean(e**2, axis=0))
    half = stats.t.ppf(0.5 + confidence / 2.0, n - 1) * std / np.sqrt(n)
    return ErrorStats(n, rms, mean, std, mean - half, mean + half)


@dataclasses.dataclass(frozen=True)
class WeakDirection:
    """A poorly identified combination: a right singular vector, by its largest loadings."""

    singular_value: float
    loadings: tuple[tuple[str, float], ...]


NULL_TOL = 1e-6
"""Norm of a parameter's loadings on the null-space singular vectors above which it is
unidentifiable (loadings of the unit-norm vectors of the column-scaled Jacobian)."""


@dataclasses.dataclass(frozen=True)
class Identifiability:
    """SVD of the column-scaled identification Jacobian of the free parameters.

    singular_values descend; condition_number = s_max / s_min (inf when s_min = 0); rank counts
    s > rank_tol * s_max; O1 = (s_1 ... s_n)^(1/n) / sqrt(m) (Borm and Menq) on the scaled
    Jacobian; weak: the n_weak smallest singular directions.

    The null space is spanned by the right singular vectors with s <= rank_tol * s_max: moving
    the parameters along one of them changes no residual to first order, so the data say nothing
    about it. identifiable (n_free,) is False for a parameter whose loadings on the null space
    have a norm above NULL_TOL (the parameter moves along an unseen direction: its variance is
    unbounded, not the truncated figure); `unidentifiable` names them, and `null_directions`
    gives each null-space vector by its loadings above 0.01 in magnitude. With full rank both
    are empty.
    """

    singular_values: np.ndarray
    condition_number: float
    rank: int
    n_free: int
    observability_o1: float
    weak: tuple[WeakDirection, ...]
    identifiable: np.ndarray = dataclasses.field(default_factory=lambda: np.ones(0, dtype=bool))
    unidentifiable: tuple[str, ...] = ()
    null_directions: tuple[WeakDirection, ...] = ()


GRAM_MAX_CONDITION = 1e5
"""Largest condition number of the column-scaled Jacobian for which its singular values and
vectors are taken from the eigen-decomposition of its normal matrix: squaring it costs the
smallest singular value a relative error of about eps cond^2 / 2 (1e-6 here), and every
singular value is then far above the rank tolerance. Above it, the SVD of the Jacobian itself."""


def analyse_jacobian(
    J: np.ndarray,
    names: tuple[str, ...],
    *,
    rank_tol: float = 1e-10,
    n_weak: int = 3,
    n_load: int = 4,
) -> tuple[Identifiability, np.ndarray, np.ndarray]:
    """Identifiability of J (m, n), and the SVD pieces (column scales, Vt) for the covariance.

    Columns are scaled to unit norm before the decomposition, except a column whose norm is at
    most rank_tol times the largest: that parameter moves no residual (to rounding) and is a
    null direction of its own, which scaling would hide. A well-conditioned tall J (scaled
    condition number up to GRAM_MAX_CONDITION) is decomposed through its n x n normal matrix
    (its eigenvectors are J's right singular vectors, the square roots of its eigenvalues J's
    singular values), which costs one product of J with itself instead of an SVD of the m x n
    matrix: at 10,000 postures (40,000 x 56) 0.02 s instead of 0.15 s. Every other J, and one
    whose normal matrix says it is ill-conditioned, gets the SVD of J itself, so that a rank
    deficiency is measured to rounding. Each right singular vector's sign is fixed (its
    largest loading positive), so that both routes name a weak direction the same way.
    """
    n = J.shape[1]
    scale = np.linalg.norm(J, axis=0)
    negligible = scale <= rank_tol * (scale.max() if scale.size else 0.0)
    scale[negligible] = 1.0
    Js = J / scale
    Js[:, negligible] = 0.0
    s_all, vt = _scaled_singular(Js)
    rank = int(np.sum(s_all > rank_tol * s_all[0])) if s_all.size and s_all[0] > 0 else 0
    cond = float(s_all[0] / s_all[-1]) if s_all.size and s_all[-1] > 0 else float("inf")
    with np.errstate(divide="ignore"):
        o1 = float(np.exp(np.mean(np.log(s_all))) / np.sqrt(J.shape[0])) if s_all.size else 0.0
    weak = []
    for k in range(1, min(n_weak, len(s_all)) + 1):
        v = vt[-k]
        order = np.argsort(-np.abs(v))[:n_load]
        weak.append(WeakDirection(float(s_all[-k]), tuple((names[i], float(v[i])) for i in order)))
    loading = null_space_loading(vt, rank)
    identifiable = loading <= NULL_TOL
    null = []
    for k in range(rank, n):
        v = vt[k]
        order = [i for i in np.argsort(-np.abs(v)) if abs(v[i]) >= 0.01]
        null.append(WeakDirection(float(s_all[k]), tuple((names[i], float(v[i])) for i in order)))
    ident = Identifiability(
        s_all,
        cond,
        rank,
        len(names),
        o1,
        tuple(weak),
        identifiable,
        tuple(nm for nm, ok in zip(names, identifiable, strict=True) if not ok),
        tuple(null),
    )
    return ident, scale, vt


def _scaled_singular(Js: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Singular values (n,), descending and padded with zeros, and right singular vectors (n, n)
    of the column-scaled Jacobian Js (m, n), by the normal matrix where that is accurate (see
    analyse_jacobian), else by the SVD; signs fixed, largest loading positive."""
    m, n = Js.shape
    s = vt = None
    if m >= n and n:
        lam, v = np.linalg.eigh(Js.T @ Js)
        lam, v = lam[::-1], v[:, ::-1]
        if lam[-1] > 0 and lam[0] <= GRAM_MAX_CONDITION**2 * lam[-1]:
            s, vt = np.sqrt(lam), np.ascontiguousarray(v.T)
    if s is None:
        # full_matrices so that a Jacobian with fewer rows than columns still yields its null space
        _, s, vt = np.linalg.svd(Js, full_matrices=m < n)
        if s.size < n:
            s = np.concatenate([s, np.zeros(n - s.size)])
    if n:
        biggest = np.argmax(np.abs(vt), axis=1)
        vt = vt * np.sign(vt[np.arange(n), biggest])[:, None]
    return s, vt


def null_space_loading(vt: np.ndarray, rank: int) -> np.ndarray:
    """Norm (n,) of each parameter's loadings on the right singular vectors beyond `rank`."""
    return np.sqrt(np.sum(vt[rank:] ** 2, axis=0))


def covariance_from_svd(
    J: np.ndarray, scale: np.ndarray, vt: np.ndarray, s: np.ndarray, sigma2: float, rank: int
) -> np.ndarray:
    """sigma2 (J^T J)^-1 from the column-scaled SVD.

    Over the identifiable subspace it is the pseudo-inverse truncated to the numerical rank.
    A parameter with a loading above NULL_TOL on the null space has unbounded variance: its
    diagonal entry is inf and its covariances NaN (the truncation would give it a small,
    false figure). Parameters that are all identifiable get the plain truncated inverse.
    """
    v = vt[:rank].T / s[:rank]
    cov = sigma2 * (v @ v.T) / scale[:, None] / scale[None, :]
    bad = null_space_loading(vt, rank) > NULL_TOL
    if np.any(bad):
        cov[bad, :] = np.nan
        cov[:, bad] = np.nan
        cov[bad, bad] = np.inf
    return cov


def standard_deviations(cov: np.ndarray) -> np.ndarray:
    """Square roots of the diagonal of a covariance; inf stays inf (unidentifiable)."""
    return np.sqrt(np.clip(np.diag(cov), 0.0, None))


def correlation(cov: np.ndarray) -> np.ndarray:
    """Correlation matrix of a covariance matrix.

    Zero variance gives zero rows; an unidentifiable parameter (infinite variance) gives NaN
    rows and columns, with 1 on the diagonal.
    """
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        c = cov / sd[:, None] / sd[None, :]
    unbounded = ~np.isfinite(sd)
    c = np.nan_to_num(c, nan=0.0, posinf=0.0, neginf=0.0)
    c[unbounded, :] = np.nan
    c[:, unbounded] = np.nan
    c[unbounded, unbounded] = 1.0
    return c
