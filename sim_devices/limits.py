"""Mechanical limits of the simulated rig: the slider strokes and the measurement device's end
stops.

- Strokes: each chain's `stroke = [lo, hi]` of the true geometry (no limit on a side the file
  leaves out); the servo controller refuses a target outside it (`in_stroke`).
- The LVDT's end stops at +/- the geometry's `device.lvdt_range` of its length Lm.
- The tilt limits of the device link's two U joints (`calib.workspace.link_tilts`: the upper one
  from vertical, the lower one from z'), one limit for both, a rig-file setting
  (`sim.u_joint_limit_deg`, default 25 deg: somewhat beyond the 20 deg that campaigns plan in).

`check` tells which end stop a pose is past, and whether it is near one: within `NEAR_LVDT` or
`NEAR_TILT`, where the rig follows the sliders exactly rather than to first order (see
`sim_devices.rig`).

Not modelled: the S joints' cone limits, collisions between links, a hard stop at the strokes'
ends (a target outside is refused instead).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from calib import Geometry
from calib.workspace import link_tilts

DEFAULT_U_JOINT_LIMIT_DEG = 25.0
STROKE_EPS = 1e-7  # m: a target this far past a stroke's end is on it (the command's resolution)
NEAR_LVDT = 1e-3  # m: some five pose periods of travel at full speed
NEAR_TILT = math.radians(0.25)  # likewise, on the 0.52 m device link

# the names of the device's limits, as `SimRig.overtravels` and its counts give them
LVDT, UPPER_U, LOWER_U, ASSEMBLY = "lvdt", "upper_u_joint", "lower_u_joint", "assembly"


@dataclasses.dataclass(frozen=True)
class DeviceLimits:
    """End stops of the measurement device: LVDT length (m) and U-joint tilt (rad)."""

    lvdt_range: float
    u_joint_tilt: float

    @classmethod
    def of(cls, truth: Geometry, u_joint_limit_deg: float) -> DeviceLimits:
        return cls(truth.lvdt_range, math.radians(u_joint_limit_deg))


def in_stroke(stroke: np.ndarray, target: float) -> bool:
    """Whether a slider target lies within its stroke [lo, hi] (NaN: no limit on that side)."""
    lo, hi = float(stroke[0]), float(stroke[1])
    return not (target < lo - STROKE_EPS or target > hi + STROKE_EPS)


def check(
    limits: DeviceLimits, pose: np.ndarray, lvdt_length: float
) -> tuple[tuple[str, str] | None, bool]:
    """Where the device is at `pose` (6,) with LVDT length `lvdt_length`: the first end stop it
    is past, as (name, what it is in words), or None; and whether it is within NEAR_LVDT or
    NEAR_TILT of one (the tilts are computed once, for both answers)."""
    upper, lower = link_tilts(np.asarray(pose, dtype=float)[None])
    tilts = ((UPPER_U, "upper", float(upper[0])), (LOWER_U, "lower", float(lower[0])))
    near = abs(lvdt_length) > limits.lvdt_range - NEAR_LVDT or any(
        t > limits.u_joint_tilt - NEAR_TILT for _, _, t in tilts
    )
    if abs(lvdt_length) > limits.lvdt_range:
        what = (
            f"LVDT at {lvdt_length * 1e3:+.3f} mm, end stops at +/-{limits.lvdt_range * 1e3:g} mm"
        )
        return (LVDT, what), near
    for name, which, tilt in tilts:
        if tilt > limits.u_joint_tilt:
            what = (
                f"{which} U joint tilted {math.degrees(tilt):.2f} deg, limit "
                f"{math.degrees(limits.u_joint_tilt):g} deg"
            )
            return (name, what), near
    return None, near
