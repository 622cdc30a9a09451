"""Time laws of the moves: a rest-to-rest trapezoidal profile of the path parameter s in [0, 1],
limited so that no slider exceeds its speed or acceleration, vectorised over moves.

For a path lambda(s), a slider's speed is lambda' s_dot and its acceleration lambda'' s_dot^2 +
lambda' s_ddot. With V = max |lambda'| and A = max |lambda''| over the path (from its waypoints),
s_dot <= min(v / V, sqrt(a / (2 A))) and s_ddot <= (a - A s_dot^2) / V keep both limits: the
slowest slider sets the time. The duration is rounded up to a whole number of setpoint periods by
slowing the profile down, which only lowers speeds and accelerations.

Not modelled: jerk limits, the servo's following error (a few tenths of a millimetre at the
default acceleration, inside the LVDT margin).
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True, eq=False)
class Profiles:
    """Trapezoidal profiles of M moves: peak path speed and acceleration (1/s, 1/s^2), the
    unrounded and rounded durations (s), and the time scale (rounded / unrounded >= 1)."""

    s_speed: np.ndarray
    s_accel: np.ndarray
    duration: np.ndarray
    stretch: np.ndarray

    @property
    def rounded(self) -> np.ndarray:
        return self.duration * self.stretch


def profiles(d1: np.ndarray, d2: np.ndarray, speed: float, accel: float, rate: float) -> Profiles:
    """Profiles of moves whose paths have max |dlambda/ds| = d1 (M,) and max |d2lambda/ds2| = d2
    (M,), for slider limits `speed`, `accel` and setpoints at `rate` Hz."""
    d1 = np.maximum(np.asarray(d1, dtype=float), 1e-12)
    d2 = np.asarray(d2, dtype=float)
    with np.errstate(divide="ignore"):
        sv = np.minimum(speed / d1, np.sqrt(accel / (2.0 * np.maximum(d2, 1e-300))))
    sa = (accel - d2 * sv * sv) / d1
    triangle = sv * sv / sa > 1.0
    sv = np.where(triangle, np.sqrt(sa), sv)
    duration = np.where(triangle, 2.0 / sv, 1.0 / sv + sv / sa)
    ticks = np.maximum(np.ceil(duration * rate - 1e-9), 1.0)
    return Profiles(sv, sa, duration, ticks / rate / duration)


def path_parameter(t: np.ndarray, move: np.ndarray, p: Profiles) -> np.ndarray:
    """s (K,) at times t (K,) from the start of move `move` (K,) of the rounded profiles."""
    tau = t / p.stretch[move]
    sv, sa, T = p.s_speed[move], p.s_accel[move], p.duration[move]
    ta = sv / sa
    s = np.where(
        tau < ta,
        0.5 * sa * tau * tau,
        np.where(tau > T - ta, 1.0 - 0.5 * sa * (T - tau) ** 2, sv * (tau - 0.5 * ta)),
    )
    return np.clip(s, 0.0, 1.0)
