"""Before/after comparison of pose errors (the paper's Table I) and hold-out splitting."""

from __future__ import annotations

import dataclasses

import numpy as np

from calib.geometry import Geometry
from calib.measurements import Measurements
from calib.model import pose_errors
from calib.statistics import ErrorStats, error_statistics


@dataclasses.dataclass(frozen=True, eq=False)
class Comparison:
    """Pose errors of one posture set under two geometries (rows where FK failed for either are
    left out and counted in `n_failed`)."""

    before: ErrorStats
    after: ErrorStats
    errors_before: np.ndarray
    errors_after: np.ndarray
    n_failed: int


def compare(before: Geometry, after: Geometry, m: Measurements) -> Comparison:
    """Table I figures of `m` under the `before` (nominal) and `after` (identified) geometries."""
    eb, _ = pose_errors(before, m)
    ea, _ = pose_errors(after, m)
    ok = np.all(np.isfinite(eb), axis=1) & np.all(np.isfinite(ea), axis=1)
    return Comparison(
        error_statistics(eb[ok]), error_statistics(ea[ok]), eb[ok], ea[ok], int(np.sum(~ok))
    )


def split_holdout(n: int, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded random split of n rows into (identification rows, hold-out rows), both sorted."""
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"hold-out fraction must lie in [0, 1), got {fraction}")
    k = round(fraction * n)
    perm = np.random.default_rng(seed).permutation(n)
    return np.sort(perm[k:]), np.sort(perm[:k])
