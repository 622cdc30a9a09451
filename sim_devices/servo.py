"""Servo axis dynamics as a pure function of (state, dt, params): a velocity- and
acceleration-limited reference, a damped transient that the reference's acceleration excites and
that settles in a few tenths of a second, and a settled control error of about 15 um.

The control error of a move (`offset`) is the controller's steady state for that command: drawn
once per command (`retarget`), normal with sigma `control_error`, clipped at `error_bound`
sigmas (a tuned loop with an integrator keeps its steady-state error bounded; the clip changes
one draw in 370 at 3 sigma). The axis is *in position* once its reference stands on the target
and the transient - the distance from `target + offset`, where the axis comes to rest - has
stayed inside `in_position_window` (and its speed below `in_position_speed`) for
`in_position_dwell` seconds. Once the reference stands on the target the transient is a free
damped oscillation that decays to nothing (`step` keeps its integration stable), so every
command the axis accepts ends in position; there it stands within `max_error` (error_bound *
control_error + in_position_window) of its target.

Not modelled: motor current limits, friction stick-slip, following-error trips, hard stops at the
stroke's ends (the rig refuses targets outside the stroke; the transient may overshoot an end by
a fraction of a millimetre). Servo faults are injected or set by the rig, not derived here.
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
    control_error: float = 15e-6  # sigma of the settled control error (m)
    error_bound: float = 3.0  # the settled control error is clipped at this many sigmas
    in_position_window: float = 10e-6  # m: the transient about target + offset
    in_position_speed: float = 2e-4  # m/s: the transient's speed
    in_position_dwell: float = 0.03  # s: both inside, continuously, before IN_POSITION

    @property
    def max_error(self) -> float:
        """Largest distance from the target at which an axis can report in position (m)."""
        return self.error_bound * self.control_error + self.in_position_window


@dataclasses.dataclass(frozen=True)
class ServoState:
    """ref, ref_vel: reference position and velocity; err, err_vel: transient; offset: the
    settled control error; settled: how long (s) the transient has been inside the in-position
    window with the reference on the target; position: where the slider actually is."""

    target: float
    ref: float
    ref_vel: float = 0.0
    err: float = 0.0
    err_vel: float = 0.0
    offset: float = 0.0
    enabled: bool = True
    fault: bool = False
    settled: float = 0.0

    @property
    def position(self) -> float:
        return self.ref + self.err + self.offset

    def in_position(self, p: ServoParams) -> bool:
        return not self.fault and self.enabled and self.settled >= p.in_position_dwell


def retarget(
    state: ServoState, target: float, p: ServoParams, rng: np.random.Generator
) -> ServoState:
    """A new target: the settled control error of this move is drawn now (one normal draw)."""
    bound = p.error_bound * p.control_error
    offset = min(bound, max(-bound, float(rng.normal(0.0, p.control_error))))
    return dataclasses.replace(state, target=float(target), offset=offset, settled=0.0)


def hold(state: ServoState, position: float) -> ServoState:
    """The axis stopped dead at `position` and faulted (a trip): its transient is gone and its
    target is where it stands, so that clearing the fault does not drive it on."""
    ref = position - state.offset
    return dataclasses.replace(
        state, target=ref, ref=ref, ref_vel=0.0, err=0.0, err_vel=0.0, fault=True, settled=0.0
    )


REST = 1e-12  # m and m/s: an axis on its target with a transient this small is left as it is
MAX_DT = 0.005  # s: a longer step is taken in equal parts no longer than this (stability)


def step(state: ServoState, dt: float, p: ServoParams) -> ServoState:
    """Advance one axis by dt. A faulted or disabled axis holds still (and is not settled); an
    axis at rest on its target (the transient below REST) only counts its settled time, and once
    that has reached the dwell the same state comes back, at no cost. Steps longer than MAX_DT
    are taken in parts, which keeps the transient's integration stable (at 6 Hz it diverges
    past about 50 ms)."""
    if dt > MAX_DT:
        n = math.ceil(dt / MAX_DT)
        for _ in range(n):
            state = _step(state, dt / n, p)
        return state
    return _step(state, dt, p)


def _step(state: ServoState, dt: float, p: ServoParams) -> ServoState:
    if state.fault or not state.enabled:
        if state.ref_vel == 0.0 and state.err_vel == 0.0 and state.settled == 0.0:
            return state
        return dataclasses.replace(state, ref_vel=0.0, err_vel=0.0, settled=0.0)
    if (
        state.ref == state.target
        and state.ref_vel == 0.0
        and abs(state.err) < REST
        and abs(state.err_vel) < REST
    ):
        if state.settled >= p.in_position_dwell:
            return state
        return dataclasses.replace(state, settled=state.settled + dt)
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
    inside = (
        ref == state.target
        and v_new == 0.0
        and abs(err) < p.in_position_window
        and abs(err_vel) < p.in_position_speed
    )
    settled = state.settled + dt if inside else 0.0
    # built directly: dataclasses.replace costs several times the arithmetic above
    return ServoState(
        state.target, ref, v_new, err, err_vel, state.offset, state.enabled, state.fault, settled
    )
