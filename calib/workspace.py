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

from calib.geometry import Geometry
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


def _u_joint_tilts(g: Geometry, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
    upper, lower = _u_joint_tilts(g, poses)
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
    over the usable LVDT range, orientations uniform within their limits. Raises ValueError when
    the subspace is (almost) empty.
    """
    ws = ws or Workspace()
    out: list[np.ndarray] = []
    got = 0
    tilt = math.radians(ws.tilt_limit_deg)
    half = g.lvdt_range - ws.lvdt_margin
    for _ in range(max_rounds):
        k = max(4 * (n - got), 64)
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
        cand = cand[inside(g, cand, ws)]
        out.append(cand)
        got += len(cand)
        if got >= n:
            return np.concatenate(out)[:n]
    raise ValueError(f"found only {got} of {n} postures inside the measurement subspace")
