"""The mechanics of the simulated rig: servo in-position.

Servo dynamics are tested through the pure functions (`servo.retarget`, `servo.step`).
"""

from __future__ import annotations

import numpy as np
import pytest

from sim_devices import servo

# -- servo in position (pure functions) ---------------------------------------------------------


def test_every_move_inside_the_stroke_ends_in_position() -> None:
    """2000 random moves inside the 0.3 m stroke (a third streamed through up to 5 intermediate
    targets, as the runtime streams setpoints), ticks of 1 ms and 4 ms: each reports in position
    within its travel time plus 1 s, standing within `max_error` of its target."""
    p = servo.ServoParams()
    rng = np.random.default_rng(2024)
    worst = 0.0
    for k in range(2000):
        dt = 1e-3 if k % 2 else 4e-3
        x0 = float(rng.uniform(0.0, 0.3))
        st = servo.ServoState(target=x0, ref=x0)
        if k % 3 == 0:
            for _ in range(int(rng.integers(1, 6))):
                st = servo.retarget(st, float(rng.uniform(0.0, 0.3)), p, rng)
                for _ in range(int(rng.integers(1, 40))):
                    st = servo.step(st, dt, p)
        scale = (0.01, 0.05, 0.3)[int(rng.choice(3, p=[0.7, 0.25, 0.05]))]
        target = float(np.clip(st.ref + rng.uniform(-scale, scale), 0.0, 0.3))
        st = servo.retarget(st, target, p, rng)
        # from full speed the wrong way: brake, travel, brake, then settle
        travel = (abs(target - st.ref) + 0.01) / p.v_max + 2 * p.v_max / p.a_max
        end = st
        t = 0.0
        while not end.in_position(p):
            assert t <= travel + 1.0, (k, x0, target, end)
            end = servo.step(end, dt, p)
            t += dt
        assert abs(end.position - target) <= p.max_error, (k, end)
        worst = max(worst, t - abs(target - st.ref) / p.v_max)
    assert worst < 1.0  # beyond the time at full speed


class _Draws:
    """A generator whose normal draws are `z` sigmas (the control error's tail, on demand)."""

    def __init__(self, z: float) -> None:
        self.z = z

    def normal(self, loc: float, scale: float) -> float:
        return loc + self.z * scale


@pytest.mark.parametrize("z", [-6.0, -3.5, 3.5, 6.0])
def test_a_control_error_in_the_tail_still_ends_in_position(z) -> None:
    """A move whose drawn control error lies 3.5 or 6 sigma out (one in 2,100 and one in 500
    million moves): in position within 2 s, standing within `max_error` of the target."""
    p = servo.ServoParams()
    st = servo.retarget(servo.ServoState(target=0.1, ref=0.1), 0.12, p, _Draws(z))
    for _ in range(2000):
        st = servo.step(st, 1e-3, p)
    assert st.in_position(p) and abs(st.position - 0.12) <= p.max_error


def test_in_position_waits_until_the_transient_has_stayed_inside_for_the_dwell() -> None:
    """An axis on its target ringing with 40 um (four times the window): not in position while
    the oscillation still leaves the window; when it reports in position, the transient has been
    inside the window for the dwell and stays inside from then on."""
    p = servo.ServoParams()
    dt = 1e-3
    st = servo.ServoState(target=0.1, ref=0.1, err=40e-6)
    trace, t_in = [], None
    for k in range(2000):
        st = servo.step(st, dt, p)
        trace.append(abs(st.err))
        if t_in is None and st.in_position(p):
            t_in = k
    assert t_in is not None
    dwell = round(p.in_position_dwell / dt)
    assert max(trace[t_in - dwell + 1 : t_in + 1]) < p.in_position_window
    assert max(trace[t_in:]) < p.in_position_window
    assert max(trace[: t_in - dwell]) >= p.in_position_window  # it had been ringing out of it


def test_the_settled_control_error_is_the_configured_sigma_clipped_at_its_bound() -> None:
    """20000 draws: none beyond error_bound sigmas, a standard deviation within 3 % of sigma
    (the clip at 3 sigma takes 1.5 % off it), and a new target restarts the dwell."""
    p = servo.ServoParams(control_error=20e-6)
    rng = np.random.default_rng(3)
    st = servo.ServoState(target=0.1, ref=0.1, settled=1.0)
    offsets = []
    for _ in range(20000):
        st = servo.retarget(st, st.target + 1e-6, p, rng)
        offsets.append(st.offset)
    assert st.settled == 0.0
    assert max(abs(x) for x in offsets) <= p.error_bound * p.control_error
    assert np.std(offsets) == pytest.approx(p.control_error, rel=0.03)


def test_a_long_tick_is_stepped_stably() -> None:
    """Ticks of 100 ms (a rig at 10 Hz): the move still ends in position, the transient never
    beyond 1 mm (whole 100 ms explicit steps of the 6 Hz transient diverge)."""
    p = servo.ServoParams()
    st = servo.retarget(servo.ServoState(target=0.1, ref=0.1), 0.15, p, np.random.default_rng(1))
    for _ in range(100):
        st = servo.step(st, 0.1, p)
        assert abs(st.err) < 1e-3
    assert st.in_position(p) and abs(st.position - 0.15) <= p.max_error
