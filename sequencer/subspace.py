"""The measurement subspace with its margins: where a planned pose may be, limit by limit.

A pose is inside when, for every true pose the model error allows (`ModelError`), the LVDT stays
within its range less its margin and the device's upper U joint within its tilt limit; and, at the
nominal, the lower U joint (its tilt plus the model error's change of link direction and
orientation) within the tilt limit, the platform's orientation within its limits, every chain
closes with its slider inside the stroke less its margin, and the pose Jacobian is conditioned
better than `max_condition`.

The worst cases are exact for the LVDT and the upper U joint: the error is a cylinder (a lateral
radius and a vertical half height), over which the farthest and nearest points from O and the
largest angle from vertical have closed forms. For the lower U joint the change of link direction
is bounded by asin(|error| / |OP|), which is conservative. Everything is vectorised over poses.

Not modelled: link-to-link collisions, the S joints' cone limits, the inclinometer's own range
(+/-30 deg, wider than any tilt limit used here).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.spatial import cKDTree

from calib.geometry import Geometry
from calib.kinematics import inverse_kinematics, pose_jacobian
from calib.workspace import link_tilts
from sequencer.limits import Limits


def lvdt_bounds(g: Geometry, limits: Limits) -> tuple[float, float]:
    """The planning bounds of |OP| (m): L0 -/+ (LVDT half range - margin)."""
    half = g.lvdt_range - limits.lvdt_margin
    return g.L0 - half, g.L0 + half


def tilt_cap(g: Geometry, limits: Limits) -> float:
    """The largest nominal link tilt (rad) whose every true pose keeps the upper U joint within
    its tilt limit, at the shortest link the LVDT allows (the worst case):
    atan2(r sin t + eh, r cos t - ez) <= T gives t <= T - asin((eh cos T + ez sin T) / r)."""
    tilt = math.radians(limits.tilt_limit_deg)
    r, _ = lvdt_bounds(g, limits)
    me = limits.model_error
    x = (me.lateral * math.cos(tilt) + me.vertical * math.sin(tilt)) / r
    return tilt - math.asin(x) if x < 1.0 else -1.0


def radial_band(g: Geometry, limits: Limits, tilt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The nominal |OP| (lo, hi) at link tilt `tilt` (rad) whose every true pose keeps the LVDT in
    range, empty (lo > hi) beyond `tilt_cap`. The band's edges are smooth in the tilt, so that a
    fraction of the band is a good coordinate (`devicecoords`)."""
    t = np.asarray(tilt, dtype=float)
    s, c = np.sin(t), np.cos(t)
    eh, ez = limits.model_error.lateral, limits.model_error.vertical
    r_min, r_max = lvdt_bounds(g, limits)
    k = s * eh + c * ez
    with np.errstate(invalid="ignore"):
        # farthest true point: hypot(r s + eh, r c + ez) <= r_max
        hi = -k + np.sqrt(k * k + r_max**2 - eh**2 - ez**2)
        # nearest true point: hypot(max(r s - eh, 0), max(r c - ez, 0)) >= r_min
        z_only = (r_min + ez) / c
        both = k + np.sqrt(np.maximum(k * k - eh**2 - ez**2 + r_min**2, 0.0))
        lo = np.where(z_only * s <= eh, z_only, both)
    hi = np.where(np.isfinite(hi) & (t <= tilt_cap(g, limits)), hi, -np.inf)
    return lo, hi


def max_tilt(g: Geometry, limits: Limits) -> float:
    """The largest link tilt (rad) at which `radial_band` is not empty; -1 if it is empty even at
    the vertical."""
    cap = tilt_cap(g, limits)
    lo, hi = radial_band(g, limits, np.array([0.0]))
    if cap < 0 or lo[0] > hi[0]:
        return -1.0
    a, b = 0.0, cap
    lo, hi = radial_band(g, limits, np.array([b]))
    if lo[0] <= hi[0]:
        return b
    for _ in range(60):
        m = 0.5 * (a + b)
        lo, hi = radial_band(g, limits, np.array([m]))
        a, b = (m, b) if lo[0] <= hi[0] else (a, m)
    return a


def condition_scale(g: Geometry) -> float:
    """The length (m) the angle columns of the pose Jacobian are divided by: the platform's mean
    S-joint radius."""
    return float(np.mean(np.linalg.norm(g.B, axis=1)))


def pose_condition(g: Geometry, poses: np.ndarray) -> np.ndarray:
    """Condition numbers (N,) of the column-scaled pose Jacobian dlambda/dX; inf where a chain
    cannot close."""
    poses = np.atleast_2d(poses)
    J = pose_jacobian(g, poses)
    J[:, :, 3:] /= condition_scale(g)
    ok = np.all(np.isfinite(J), axis=(1, 2))
    out = np.full(len(poses), np.inf)
    if np.any(ok):
        s = np.linalg.svd(J[ok], compute_uv=False)
        out[ok] = s[:, 0] / s[:, -1]
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class Evaluation:
    """Every limit of N poses, worst cases under the model error (m, rad).

    lvdt: nominal LVDT reading; lvdt_low, lvdt_high: lowest and highest true reading the model
    error allows; tilt_upper, tilt_lower: largest true U-joint tilts; platform_tilt: max(|psi|,
    |theta|); phi: |phi|; sliders (N, 6): nominal inverse kinematics (NaN where a chain cannot
    close); stroke_slack (N, 6): distance to the nearer stroke end less the margin (negative:
    outside); condition: of the pose Jacobian (NaN where not evaluated); `limits`, the geometry's
    LVDT range and strokes for the messages.
    """

    lvdt: np.ndarray
    lvdt_low: np.ndarray
    lvdt_high: np.ndarray
    tilt_upper: np.ndarray
    tilt_lower: np.ndarray
    platform_tilt: np.ndarray
    phi: np.ndarray
    sliders: np.ndarray
    stroke_slack: np.ndarray
    condition: np.ndarray
    limits: Limits
    lvdt_range: float

    @property
    def lvdt_limit(self) -> float:
        return self.lvdt_range - self.limits.lvdt_margin

    def checks(self) -> dict[str, np.ndarray]:
        """Per limit, a mask (N,) of the poses that keep it."""
        lim = self.limits
        tilt = math.radians(lim.tilt_limit_deg)
        with np.errstate(invalid="ignore"):
            return {
                "reach": np.all(np.isfinite(self.sliders), axis=1),
                "lvdt": (self.lvdt_low >= -self.lvdt_limit) & (self.lvdt_high <= self.lvdt_limit),
                "tilt_upper": self.tilt_upper <= tilt,
                "tilt_lower": self.tilt_lower <= tilt,
                "platform_tilt": self.platform_tilt <= math.radians(lim.platform_tilt_deg),
                "phi": self.phi <= math.radians(lim.phi_limit_deg),
                "stroke": np.all(self.stroke_slack >= 0.0, axis=1),
                "condition": ~(self.condition > lim.max_condition),
            }

    @property
    def ok(self) -> np.ndarray:
        """Poses (N,) inside on every limit."""
        out = np.ones(len(self.lvdt), dtype=bool)
        for mask in self.checks().values():
            out &= mask
        return out

    def why(self, i: int) -> str:
        """What the i-th pose violates first, in a person's units."""
        lim = self.limits
        failed = [k for k, m in self.checks().items() if not m[i]]
        if not failed:
            return "inside"
        k = failed[0]
        if k == "reach":
            chains = np.flatnonzero(~np.isfinite(self.sliders[i])) + 1
            return f"unreachable: chain {', '.join(map(str, chains))} cannot close"
        if k == "lvdt":
            lo, hi = self.lvdt_low[i] * 1e3, self.lvdt_high[i] * 1e3
            return (
                f"LVDT {self.lvdt[i] * 1e3:+.2f} mm at the nominal, {lo:+.2f} to {hi:+.2f} mm "
                f"with the model error, outside +/-{self.lvdt_limit * 1e3:.2f} mm "
                f"(range less the margin)"
            )
        if k in ("tilt_upper", "tilt_lower"):
            which = "upper" if k == "tilt_upper" else "lower"
            v = math.degrees(getattr(self, k)[i])
            return (
                f"{which} U joint tilted up to {v:.2f} deg with the model error, "
                f"beyond {lim.tilt_limit_deg:g} deg"
            )
        if k == "platform_tilt":
            return (
                f"platform tilted {math.degrees(self.platform_tilt[i]):.2f} deg, "
                f"beyond {lim.platform_tilt_deg:g} deg"
            )
        if k == "phi":
            return f"phi {math.degrees(self.phi[i]):.2f} deg, beyond {lim.phi_limit_deg:g} deg"
        if k == "stroke":
            j = int(np.argmin(self.stroke_slack[i]))
            return (
                f"slider {j + 1} at {self.sliders[i, j] * 1e3:.2f} mm, "
                f"{-self.stroke_slack[i, j] * 1e3:.2f} mm past its stroke less the margin "
                f"({lim.stroke_margin * 1e3:g} mm)"
            )
        return f"condition number {self.condition[i]:.3g} above {lim.max_condition:g} (singular)"


CHUNK = 65_536  # rows evaluated at once: bounds the memory of the (N, 6, 3) intermediates


def slider_positions(g: Geometry, poses: np.ndarray) -> np.ndarray:
    """Inverse kinematics (N, 6) of poses (N, 6), in chunks of CHUNK rows."""
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    if len(poses) <= CHUNK:
        return inverse_kinematics(g, poses)
    return np.concatenate(
        [inverse_kinematics(g, poses[i : i + CHUNK]) for i in range(0, len(poses), CHUNK)]
    )


def evaluate(
    g: Geometry,
    limits: Limits,
    poses: np.ndarray,
    sliders: np.ndarray | None = None,
    *,
    condition: bool = True,
) -> Evaluation:
    """Evaluate every limit for poses (N, 6); `sliders` are their inverse kinematics if already
    known; `condition=False` skips the (costly) condition numbers, left NaN. Large N is
    evaluated in chunks of CHUNK rows."""
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    if len(poses) > CHUNK:
        parts = [
            evaluate(
                g,
                limits,
                poses[i : i + CHUNK],
                None if sliders is None else sliders[i : i + CHUNK],
                condition=condition,
            )
            for i in range(0, len(poses), CHUNK)
        ]
        fields = {
            f.name: np.concatenate([getattr(e, f.name) for e in parts])
            for f in dataclasses.fields(Evaluation)
            if f.name not in ("limits", "lvdt_range")
        }
        return Evaluation(**fields, limits=limits, lvdt_range=g.lvdt_range)
    n = len(poses)
    lam = inverse_kinematics(g, poses) if sliders is None else np.asarray(sliders, dtype=float)
    me = limits.model_error
    eh, ez = me.lateral, me.vertical
    pos = poses[:, :3]
    ph = np.hypot(pos[:, 0], pos[:, 1])
    pz = pos[:, 2]
    r = np.linalg.norm(pos, axis=1)
    r_far = np.hypot(ph + eh, np.abs(pz) + ez)
    r_near = np.hypot(np.maximum(ph - eh, 0.0), np.maximum(np.abs(pz) - ez, 0.0))
    upper, lower = link_tilts(poses)
    with np.errstate(invalid="ignore", divide="ignore"):
        tilt_upper = np.where(pz - ez > 0, np.arctan2(ph + eh, pz - ez), np.pi)
        turn = np.arcsin(np.clip(me.radius / r, 0.0, 1.0))
    tilt_lower = lower + turn + math.radians(me.orientation_deg)
    st = g.stroke
    lo = np.where(np.isfinite(st[:, 0]), st[:, 0] + limits.stroke_margin, -np.inf)
    hi = np.where(np.isfinite(st[:, 1]), st[:, 1] - limits.stroke_margin, np.inf)
    with np.errstate(invalid="ignore"):
        slack = np.minimum(lam - lo, hi - lam)
    slack = np.where(np.isfinite(lam), slack, -np.inf)
    cond = pose_condition(g, poses) if condition else np.full(n, np.nan)
    return Evaluation(
        lvdt=r - g.L0,
        lvdt_low=r_near - g.L0,
        lvdt_high=r_far - g.L0,
        tilt_upper=np.maximum(tilt_upper, upper),
        tilt_lower=tilt_lower,
        platform_tilt=np.max(np.abs(poses[:, 3:5]), axis=1),
        phi=np.abs(poses[:, 5]),
        sliders=lam,
        stroke_slack=slack,
        condition=cond,
        limits=limits,
        lvdt_range=g.lvdt_range,
    )


def sample(g: Geometry, limits: Limits, n: int, rng: np.random.Generator) -> np.ndarray:
    """n seeded random poses (n, 6) inside, possibly fewer if the subspace is nearly empty.

    Link directions uniform over the spherical cap where the radial band is not empty, |OP|
    uniform over the band at that tilt, orientations uniform within their limits; the poses
    failing any other limit are drawn again (at most 50 rounds).
    """
    t_max = max_tilt(g, limits)
    if t_max < 0 or n <= 0:
        return np.empty((0, 6))
    out: list[np.ndarray] = []
    got = 0
    for _ in range(50):
        k = max(2 * (n - got), 64)
        cos_t = rng.uniform(math.cos(t_max), 1.0, k)
        az = rng.uniform(-math.pi, math.pi, k)
        tilt = np.arccos(cos_t)
        lo, hi = radial_band(g, limits, tilt)
        r = lo + rng.uniform(0.0, 1.0, k) * (hi - lo)
        sin_t = np.sin(tilt)
        pos = r[:, None] * np.stack([sin_t * np.cos(az), sin_t * np.sin(az), cos_t], axis=1)
        ang = np.radians(
            rng.uniform(-1.0, 1.0, (k, 3))
            * [limits.platform_tilt_deg, limits.platform_tilt_deg, limits.phi_limit_deg]
        )
        cand = np.concatenate([pos, ang], axis=1)[lo <= hi]
        cand = cand[evaluate(g, limits, cand).ok]
        out.append(cand)
        got += len(cand)
        if got >= n:
            break
    return np.concatenate(out)[:n]


def thin(sliders: np.ndarray, separation: float) -> np.ndarray:
    """Indices (sorted) of a subset of the rows of `sliders` (M, 6) no two of which are closer than
    `separation` (max over the sliders, m): each row is kept unless an earlier kept row is too
    close. Deterministic, O(M log M) for well-spread rows."""
    m = len(sliders)
    if separation <= 0 or m < 2:
        return np.arange(m)
    pairs = cKDTree(sliders).query_pairs(separation * (1 - 1e-12), p=np.inf, output_type="ndarray")
    if len(pairs) == 0:
        return np.arange(m)
    pairs = np.sort(pairs, axis=1)
    order = np.lexsort((pairs[:, 0], pairs[:, 1]))
    later, earlier = pairs[order, 1], pairs[order, 0]
    starts = np.searchsorted(later, np.arange(m + 1))
    keep = np.ones(m, dtype=bool)
    for j in np.unique(later):
        if np.any(keep[earlier[starts[j] : starts[j + 1]]]):
            keep[j] = False
    return np.flatnonzero(keep)
