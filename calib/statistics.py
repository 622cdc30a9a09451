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


@dataclasses.dataclass(frozen=True)
class Identifiability:
    """SVD of the column-scaled identification Jacobian of the free parameters.

    singular_values descend; condition_number = s_max / s_min; rank counts s > rank_tol * s_max;
    O1 = (s_1 ... s_n)^(1/n) / sqrt(m) (Borm and Menq) on the scaled Jacobian.
    """

    singular_values: np.ndarray
    condition_number: float
    rank: int
    n_free: int
    observability_o1: float
    weak: tuple[WeakDirection, ...]


def analyse_jacobian(
    J: np.ndarray,
    names: tuple[str, ...],
    *,
    rank_tol: float = 1e-10,
    n_weak: int = 3,
    n_load: int = 4,
) -> tuple[Identifiability, np.ndarray, np.ndarray]:
    """Identifiability of J (m, n), and the SVD pieces (column scales, Vt) for the covariance."""
    scale = np.linalg.norm(J, axis=0)
    scale[scale == 0] = 1.0
    _, s, vt = np.linalg.svd(J / scale, full_matrices=False)
    rank = int(np.sum(s > rank_tol * s[0])) if s.size else 0
    cond = float(s[0] / s[-1]) if s.size and s[-1] > 0 else float("inf")
    with np.errstate(divide="ignore"):
        o1 = float(np.exp(np.mean(np.log(s))) / np.sqrt(J.shape[0])) if s.size else 0.0
    weak = []
    for k in range(1, min(n_weak, len(s)) + 1):
        v = vt[-k]
        order = np.argsort(-np.abs(v))[:n_load]
        weak.append(WeakDirection(float(s[-k]), tuple((names[i], float(v[i])) for i in order)))
    return Identifiability(s, cond, rank, len(names), o1, tuple(weak)), scale, vt


def covariance_from_svd(
    J: np.ndarray, scale: np.ndarray, vt: np.ndarray, s: np.ndarray, sigma2: float, rank: int
) -> np.ndarray:
    """sigma2 (J^T J)^-1 from the column-scaled SVD, truncated to the numerical rank."""
    v = vt[:rank].T / s[:rank]
    cov_scaled = v @ v.T
    return sigma2 * cov_scaled / scale[:, None] / scale[None, :]


def correlation(cov: np.ndarray) -> np.ndarray:
    """Correlation matrix of a covariance matrix (zero variance gives zero rows)."""
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        c = cov / sd[:, None] / sd[None, :]
    return np.nan_to_num(c)
