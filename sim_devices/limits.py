"""Mechanical limits of the simulated rig: the slider strokes and the measurement device's end
stops.

- Strokes: each chain's `stroke = [lo, hi]` of the true geometry (no limit on a side the file
  leaves out); the servo controller refuses a target outside it (`in_stroke`).
- The LVDT's end stops at +/- the geometry's `device.lvdt_range` of its length Lm.
- The tilt limits of the device link's two U joints (`calib.workspace.link_tilts`: the upper one
  from vertical, the lower one from z'), one limit for both, a rig-file setting
  (`sim.u_joint_limit_deg`, default 25 deg: somewhat beyond the 20 deg that campaigns plan in).

`beyond` tells which end stop a pose is past; `NEAR_LVDT` and `NEAR_TILT` say how close to them
the rig follows the sliders exactly rather than to first order (see `sim_devices.rig`).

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
NEAR_LVDT = 1e-3  # m
NEAR_TILT = math.radians(0.25)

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

    def tightened(self, lvdt_by: float, tilt_by: float) -> DeviceLimits:
        """These limits moved inwards (m, rad): where a pose counts as near them."""
        return DeviceLimits(self.lvdt_range - lvdt_by, self.u_joint_tilt - tilt_by)


def in_stroke(stroke: np.ndarray, target: float) -> bool:
    """Whether a slider target lies within its stroke [lo, hi] (NaN: no limit on that side)."""
    lo, hi = float(stroke[0]), float(stroke[1])
    return not (target < lo - STROKE_EPS or target > hi + STROKE_EPS)


def beyond(limits: DeviceLimits, pose: np.ndarray, lvdt_length: float) -> tuple[str, str] | None:
    """The first end stop the device is past at `pose` (6,) with LVDT length `lvdt_length`:
    (name, what it is in words), or None when it is inside all of them."""
    if abs(lvdt_length) > limits.lvdt_range:
        return LVDT, (
            f"LVDT at {lvdt_length * 1e3:+.3f} mm, end stops at +/-{limits.lvdt_range * 1e3:g} mm"
        )
    upper, lower = link_tilts(np.asarray(pose, dtype=float)[None])
    for name, which, tilt in ((UPPER_U, "upper", upper[0]), (LOWER_U, "lower", lower[0])):
        if tilt > limits.u_joint_tilt:
            return name, (
                f"{which} U joint tilted {math.degrees(tilt):.2f} deg, limit "
                f"{math.degrees(limits.u_joint_tilt):g} deg"
            )
    return None
