"""The measurement subspace: postures the robot can reach with the device attached.

A posture is inside when every chain closes (eq. 2 has a real root), every slider is inside its
stroke, the device's LVDT is inside its range, both device U joints are within their tilt limit,
and the platform orientation is within its limits. `sample_postures` draws seeded random postures
inside it, spread over the device's spherical shell.

Not modelled: link-to-link collisions and the S joints' cone limits.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from calib.errors import GeometryError
from calib.geometry import N_CHAINS, Geometry
from calib.kinematics import inverse_kinematics
from calib.rotation import euler_matrix


@dataclasses.dataclass(frozen=True)
class Workspace:
    """Limits of the measurement subspace (angles in degrees, lengths in m).

    lvdt_margin keeps planned postures this far inside the LVDT range, stroke_margin inside the
    slider stroke, so that the real robot, which differs from its nominal model, still lands
    inside.
    """

    tilt_limit_deg: float = 20.0
    platform_tilt_deg: float = 6.0
    phi_limit_deg: float = 15.0
    lvdt_margin: float = 0.002
    stroke_margin: float = 0.005

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"workspace.{f.name} must be a non-negative number, got {v!r}")


def link_tilts(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angles (rad) of the device link from vertical (upper U joint) and from z' (lower U joint)."""
    pos = poses[:, :3]
    u = pos / np.linalg.norm(pos, axis=1)[:, None]
    upper = np.arccos(np.clip(u[:, 2], -1.0, 1.0))
    zp = euler_matrix(poses[:, 3], poses[:, 4], poses[:, 5])[:, :, 2]
    lower = np.arccos(np.clip(np.einsum("ni,ni->n", u, zp), -1.0, 1.0))
    return upper, lower


def inside(g: Geometry, poses: np.ndarray, ws: Workspace | None = None) -> np.ndarray:
    """Boolean mask (N,) of the poses (N, 6) inside the measurement subspace."""
    ws = ws or Workspace()
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    length = np.linalg.norm(poses[:, :3], axis=1) - g.L0
    ok = np.abs(length) <= g.lvdt_range - ws.lvdt_margin
    upper, lower = link_tilts(poses)
    tilt = math.radians(ws.tilt_limit_deg)
    ok &= (upper <= tilt) & (lower <= tilt)
    ok &= np.all(np.abs(poses[:, 3:5]) <= math.radians(ws.platform_tilt_deg), axis=1)
    ok &= np.abs(poses[:, 5]) <= math.radians(ws.phi_limit_deg)
    lam = inverse_kinematics(g, poses)
    with np.errstate(invalid="ignore"):
        ok &= np.all(np.isfinite(lam), axis=1)
        st = g.stroke
        has = np.isfinite(st)
        lo = np.where(has[:, 0], st[:, 0] + ws.stroke_margin, -np.inf)
        hi = np.where(has[:, 1], st[:, 1] - ws.stroke_margin, np.inf)
        ok &= np.all((lam >= lo) & (lam <= hi), axis=1)
    return ok


def sample_postures(
    g: Geometry,
    n: int,
    rng: np.random.Generator,
    ws: Workspace | None = None,
    max_rounds: int = 200,
) -> np.ndarray:
    """n random postures (n, 6) inside the subspace, by rejection sampling.

    Directions are uniform over the spherical cap of the upper U joint's tilt limit, radii uniform
    over the usable LVDT range, orientations uniform within their limits. Candidates are drawn in
    rounds of 4x the postures still missing (at least 64, at most MAX_ROUND, which bounds the
    memory), up to max_rounds times 4n candidates in all. Raises GeometryError (naming
    `g.source` and saying which constraint excludes the postures) when the subspace is empty: no
    posture among the first EMPTY_AFTER candidates, or an LVDT range no larger than the margin;
    and when it is so thin that the candidates run out before n postures are found.
    """
    ws = ws or Workspace()
    out: list[np.ndarray] = []
    got = tried = 0
    tilt = math.radians(ws.tilt_limit_deg)
    half = g.lvdt_range - ws.lvdt_margin
    if half <= 0:
        raise GeometryError(
            g.source,
            "device.lvdt_range",
            "no posture of the workspace is reachable: the LVDT range "
            f"+/-{g.lvdt_range * 1e3:g} mm leaves nothing inside the planning margin of "
            f"{ws.lvdt_margin * 1e3:g} mm",
        )
    drawn: list[np.ndarray] = []  # the candidates while none is inside, to tell why
    budget = max_rounds * max(4 * n, 64)
    while tried < budget:
        k = min(max(4 * (n - got), 64), MAX_ROUND)
        cos_t = rng.uniform(math.cos(tilt), 1.0, k)
        az = rng.uniform(-math.pi, math.pi, k)
        sin_t = np.sqrt(1.0 - cos_t**2)
        r = g.L0 + rng.uniform(-half, half, k)
        pos = r[:, None] * np.stack([sin_t * np.cos(az), sin_t * np.sin(az), cos_t], axis=1)
        ang = np.radians(
            rng.uniform(-1, 1, (k, 3))
            * [ws.platform_tilt_deg, ws.platform_tilt_deg, ws.phi_limit_deg]
        )
        cand = np.concatenate([pos, ang], axis=1)
        tried += k
        if got == 0:
            drawn.append(cand)
        kept = cand[inside(g, cand, ws)]
        out.append(kept)
        got += len(kept)
        if got >= n:
            return np.concatenate(out)[:n]
        if got == 0 and tried >= EMPTY_AFTER:
            break
    if got == 0:
        raise GeometryError(
            g.source,
            "mechanism",
            f"no posture of the workspace is reachable: of {tried} postures drawn where the "
            f"device can be ({_limits(g, ws)}), "
            f"{unreachable_reason(g, np.concatenate(drawn), ws)}",
        )
    raise GeometryError(
        g.source,
        "mechanism",
        f"the workspace is almost empty: {got} of {tried} postures drawn where the device can be "
        f"({_limits(g, ws)}) are reachable, fewer than the {n} asked for",
    )


EMPTY_AFTER = 20_000
"""Candidates after which a sampler that found no posture at all calls the subspace empty."""
MAX_ROUND = 131_072
"""Most candidates drawn at once (about 100 MB of temporaries in the kinematics)."""


def _limits(g: Geometry, ws: Workspace) -> str:
    return (
        f"device link within {ws.tilt_limit_deg:g} deg of vertical, "
        f"{(g.L0 - g.lvdt_range + ws.lvdt_margin) * 1e3:.1f} to "
        f"{(g.L0 + g.lvdt_range - ws.lvdt_margin) * 1e3:.1f} mm long; platform tilt within "
        f"{ws.platform_tilt_deg:g} deg, phi within {ws.phi_limit_deg:g} deg"
    )


def _chains(idx: list[int]) -> str:
    """'chain 3' or 'chains 1, 2, 5' (numbered from 1)."""
    return ("chain " if len(idx) == 1 else "chains ") + ", ".join(str(c + 1) for c in idx)


def unreachable_reason(
    g: Geometry,
    poses: np.ndarray,
    ws: Workspace | None = None,
    *,
    stroke_margin: float | None = None,
) -> str:
    """Why none of `poses` (N, 6) is inside, in the user's terms: the first constraint, chain by
    chain, that excludes them all (closure of eq. 2, then the slider strokes, kept
    `stroke_margin` inside their ends, default the workspace's; negative widens them), or the
    device's U-joint and orientation limits. Meant for poses within the device's reach."""
    ws = ws or Workspace()
    margin = ws.stroke_margin if stroke_margin is None else stroke_margin
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    lam = inverse_kinematics(g, poses)
    closes = np.isfinite(lam)
    never = [c for c in range(N_CHAINS) if not closes[:, c].any()]
    if never:
        lengths = sorted({f"{g.l[c]:g}" for c in never})
        return (
            f"{_chains(never)} close at none of them: a link of {' or '.join(lengths)} m cannot "
            "span the distance from the S joint to the rail"
        )
    every = np.all(closes, axis=1)
    if not every.any():
        return "each chain closes at some of them but never all six at once"
    lam = lam[every]
    has = np.isfinite(g.stroke)
    lo = np.where(has[:, 0], g.stroke[:, 0] + margin, -np.inf)
    hi = np.where(has[:, 1], g.stroke[:, 1] - margin, np.inf)
    within = (lam >= lo) & (lam <= hi)
    out = [c for c in range(N_CHAINS) if not within[:, c].any()]
    if margin > 0:
        usable = f"its stroke less the {margin * 1e3:g} mm margin"
    elif margin < 0:
        usable = f"its stroke with {-margin * 1e3:g} mm of tolerance"
    else:
        usable = "its stroke"
    if out:
        c = out[0]
        return (
            f"every chain closes but the {'slider' if len(out) == 1 else 'sliders'} of "
            f"{_chains(out)} {'is' if len(out) == 1 else 'are'} never inside the stroke: "
            f"chain {c + 1}'s would sit at {lam[:, c].min():.4g} to {lam[:, c].max():.4g} m, "
            f"{usable} is {lo[c]:.4g} to {hi[c]:.4g} m"
        )
    if not np.all(within, axis=1).any():
        return "every slider is inside its stroke at some of them but never all six at once"
    return "the device's lower U joint or the platform's orientation limits exclude them all"
