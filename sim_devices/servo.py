"""Servo axis dynamics as a pure function of (state, target, dt): a velocity- and
acceleration-limited reference, a damped transient that the reference's acceleration excites and
that settles in a few tenths of a second, and a control error of about 15 um once settled.

Not modelled: motor current limits, friction stick-slip, following-error trips (a servo fault is
injected, not derived).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np


@dataclasses.dataclass(frozen=True)
class ServoParams:
    """Dynamics of one axis (SI units)."""

    v_max: float = 0.05
    a_max: float = 0.5
    natural_hz: float = 6.0
    damping: float = 0.35
    coupling: float = 5e-4  # following error per m/s^2 of reference acceleration (s^2)
    control_error: float = 15e-6
    jitter: float = 0.8e-6
    in_position_window: float = 50e-6
    in_position_speed: float = 2e-4


@dataclasses.dataclass(frozen=True)
class ServoState:
    """ref, ref_vel: reference position and velocity; err, err_vel: transient; offset: the
    settled control error; position: where the slider actually is."""

    target: float
    ref: float
    ref_vel: float = 0.0
    err: float = 0.0
    err_vel: float = 0.0
    offset: float = 0.0
    enabled: bool = True
    fault: bool = False

    @property
    def position(self) -> float:
        return self.ref + self.err + self.offset

    def in_position(self, p: ServoParams) -> bool:
        moving = abs(self.ref_vel) > 0 or abs(self.err_vel) > p.in_position_speed
        return (
            not self.fault
            and self.enabled
            and not moving
            and abs(self.position - self.target) < p.in_position_window
        )


def retarget(
    state: ServoState, target: float, p: ServoParams, rng: np.random.Generator
) -> ServoState:
    """A new target: the settled control error of this move is drawn now."""
    return dataclasses.replace(
        state, target=float(target), offset=float(rng.normal(0.0, p.control_error))
    )


REST = 1e-12  # m and m/s: an axis on its target with a transient this small is left as it is


def step(state: ServoState, dt: float, p: ServoParams) -> ServoState:
    """Advance one axis by dt. A faulted or disabled axis holds still; so does an axis at rest
    on its target (the transient below REST: the same state comes back, at no cost)."""
    if state.fault or not state.enabled:
        if state.ref_vel == 0.0 and state.err_vel == 0.0:
            return state
        return dataclasses.replace(state, ref_vel=0.0, err_vel=0.0)
    if (
        state.ref == state.target
        and state.ref_vel == 0.0
        and abs(state.err) < REST
        and abs(state.err_vel) < REST
    ):
        return state
    dist = state.target - state.ref
    v = state.ref_vel
    # accelerate towards the target, brake so as to stop on it, never exceed v_max
    stop_dist = v * v / (2.0 * p.a_max)
    direction = math.copysign(1.0, dist) if dist else 0.0
    if abs(dist) <= max(p.a_max * dt * dt, 1e-9) and abs(v) <= p.a_max * dt:
        ref, v_new, acc = state.target, 0.0, -v / dt
    else:
        if abs(dist) <= stop_dist and v * direction > 0:
            acc = -math.copysign(v * v / (2.0 * abs(dist)) if dist else p.a_max, v)
            acc = max(-p.a_max, min(p.a_max, acc))
        else:
            acc = direction * p.a_max
        v_new = max(-p.v_max, min(p.v_max, v + acc * dt))
        ref = state.ref + 0.5 * (v + v_new) * dt
        if (state.target - ref) * direction < 0:  # overshot in one step: land on it
            ref, v_new = state.target, 0.0
        acc = (v_new - v) / dt
    w = 2.0 * math.pi * p.natural_hz
    err_acc = -2.0 * p.damping * w * state.err_vel - w * w * state.err - p.coupling * w * w * acc
    err_vel = state.err_vel + err_acc * dt
    err = state.err + err_vel * dt
    return dataclasses.replace(state, ref=ref, ref_vel=v_new, err=err, err_vel=err_vel)
