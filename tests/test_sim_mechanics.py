"""The mechanics of the simulated rig: servo in-position, slider strokes, the measurement device's
end stops.

Servo dynamics are tested through the pure functions (`servo.retarget`, `servo.step`); the rig
through `SimRig.on_frame` and `SimRig.advance` (commands in, frames out, no bus).
"""

from __future__ import annotations

import logging
import math

import can
import numpy as np
import pytest

from calib import hexaslide, inverse_kinematics
from calib.workspace import link_tilts
from drivers.clock import ScaledClock
from drivers.dbc import load_database
from sim_devices import ErrorModel, limits, servo, true_geometry
from sim_devices.rig import Rates, SimConfig, SimRig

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


# -- the rig: strokes and end stops --------------------------------------------------------------

DB = load_database()
CMD = [DB.get_message_by_name(f"SERVO_CMD{i}") for i in range(1, 7)]
STATUS = {DB.get_message_by_name(f"SERVO_STATUS{i}").frame_id: i - 1 for i in range(1, 7)}
STATUS_SPEC = DB.get_message_by_name("SERVO_STATUS1")


def _rig(config: SimConfig | None = None) -> SimRig:
    nominal = hexaslide()
    truth = true_geometry(nominal, ErrorModel(), np.random.default_rng(1))
    return SimRig(nominal, truth, config or SimConfig(), ScaledClock(1.0))


def _command(rig: SimRig, targets, *, clear: bool = False, seq: int = 1) -> None:
    for spec, x in zip(CMD, targets, strict=True):
        data = spec.encode({"TARGET": float(x), "ENABLE": 1, "CLEAR_FAULT": int(clear), "SEQ": seq})
        rig.on_frame(can.Message(arbitration_id=spec.frame_id, data=data), 0.0, 0.0)


def _status(frames: list[can.Message]) -> list[dict]:
    """The last SERVO_STATUS of each axis among `frames`."""
    last: dict[int, dict] = {}
    for m in frames:
        if m.arbitration_id in STATUS:
            last[STATUS[m.arbitration_id]] = STATUS_SPEC.decode(m.data)
    return [last[i] for i in range(6)]


def _sane(rig: SimRig, tol: float = 1e-7) -> None:
    """The true pose is the true robot's at the sliders (its inverse kinematics gives them back
    to `tol`), inside every end stop."""
    lam = inverse_kinematics(rig.truth, rig.pose[None])[0]
    assert np.max(np.abs(lam - rig.sliders())) < tol, (lam, rig.sliders())
    assert abs(rig._readings[0]) <= rig.truth.lvdt_range
    upper, lower = link_tilts(rig.pose[None])
    assert max(upper[0], lower[0]) <= rig.limits.u_joint_tilt


def _home(rig: SimRig) -> np.ndarray:
    return np.array([a.target for a in rig.axes])


def test_a_target_outside_the_stroke_is_refused_with_a_latched_servo_fault() -> None:
    """Axis 1 commanded 10 mm past its stroke's end: it does not move, its status says FAULT and
    not in position, the others carry on; a CLEAR_FAULT with a target inside clears it. A target
    on the stroke's end (up to the command's resolution) is accepted."""
    rig = _rig()
    rig.advance(0.1)
    home, before = _home(rig), rig.sliders()
    lo, hi = rig.truth.stroke[0]
    bad = home.copy()
    bad[0] = hi + 0.01
    _command(rig, bad)
    status = _status(rig.advance(1.0))
    assert rig.sliders()[0] == before[0]
    assert [s["FAULT"] for s in status] == [1, 0, 0, 0, 0, 0]
    assert status[0]["IN_POSITION"] == 0 and all(s["IN_POSITION"] for s in status[1:])
    assert rig.counts[("stroke", "servo0")] == 1 and not rig.overtravels
    _sane(rig)
    _command(rig, home, clear=True, seq=2)
    status = _status(rig.advance(0.5))
    assert [s["FAULT"] for s in status] == [0] * 6 and all(s["IN_POSITION"] for s in status)
    assert limits.in_stroke(rig.truth.stroke[0], hi + 0.5e-7)
    assert limits.in_stroke(rig.truth.stroke[0], lo)
    assert not limits.in_stroke(rig.truth.stroke[0], lo - 1e-6)
    assert limits.in_stroke(np.array([np.nan, np.nan]), 5.0)  # no stroke given: no limit


def test_driving_the_lvdt_past_its_end_stop_is_one_overtravel(caplog) -> None:
    """The platform commanded 16 mm up, past the LVDT's +12.7 mm: one overtravel ('lvdt'), one
    error logged, every axis faulted in its status frames and held, the true pose stopped within
    0.3 mm of the end stop (sane: the true robot's at the sliders); then a CLEAR_FAULT home
    moves back without another one."""
    rig = _rig()
    rig.advance(0.1)
    home = _home(rig)
    up = inverse_kinematics(rig.nominal, np.array([[0, 0, rig.nominal.L0 + 0.016, 0, 0, 0]]))[0]
    with caplog.at_level(logging.ERROR, logger="sim_devices.rig"):
        _command(rig, up)
        status = _status(rig.advance(1.5))
        held = rig.pose.copy()
        rig.advance(1.0)
    (ot,) = rig.overtravels
    assert ot[1] == "lvdt" and np.array_equal(ot[2], held) and 0 < ot[0] < 1.6
    assert rig.counts[("overtravel", "lvdt")] == 1
    (rec,) = [r for r in caplog.records if "overtravel" in r.getMessage()]
    assert "LVDT" in rec.getMessage() and "true pose" in rec.getMessage()
    assert all(s["FAULT"] == 1 and s["IN_POSITION"] == 0 for s in status)
    assert np.array_equal(rig.pose, held)  # held still after the stop
    assert rig.truth.lvdt_range - 0.3e-3 < rig._readings[0] <= rig.truth.lvdt_range
    _sane(rig)
    _command(rig, home, clear=True, seq=2)
    status = _status(rig.advance(2.0))
    assert [s["FAULT"] for s in status] == [0] * 6 and all(s["IN_POSITION"] for s in status)
    assert len(rig.overtravels) == 1
    _sane(rig)


@pytest.mark.parametrize(
    ("tilt", "platform", "limit"),
    [(11.0, 11.0, "upper_u_joint"), (0.0, 10.0, "lower_u_joint")],
)
def test_tilting_a_u_joint_past_its_limit_is_an_overtravel(tilt, platform, limit) -> None:
    """With sim.u_joint_limit_deg = 8, the true robot commanded to a pose on the LVDT's
    mid-range sphere with the link tilted 11 deg towards x and the platform with it (the upper
    U joint), or the link vertical and the platform turned 10 deg about Y (the lower one, the
    link against z'): the move stops on the named joint's limit, every axis faulted, its tilt
    within the limit and at most 0.3 deg short of it."""
    rig = _rig(SimConfig(u_joint_limit_deg=8.0))
    r, t = rig.truth.L0, math.radians(tilt)
    pose = [r * math.sin(t), 0.0, r * math.cos(t), 0.0, math.radians(platform), 0.0]
    target = inverse_kinematics(rig.truth, np.array([pose]))[0]
    _command(rig, target)
    status = _status(rig.advance(2.0))
    assert [o[1] for o in rig.overtravels] == [limit]
    assert all(s["FAULT"] for s in status)
    tilt = link_tilts(rig.pose[None])[0 if limit == "upper_u_joint" else 1][0]
    assert math.radians(7.7) < tilt <= math.radians(8.0)
    _sane(rig)


def test_random_slider_targets_never_make_the_true_pose_nonsense() -> None:
    """15 random targets anywhere in the strokes (most far outside the device's reach), each
    with a CLEAR_FAULT: at every pose update the true pose is inside every end stop and the
    true robot's at the sliders to 1 mm (while it moves far from the stops it is first order
    from the last exact solution); once the axes stand still (held by an overtravel or in
    position), exactly; at most one overtravel a target, each counted."""
    quick = Rates(250.0, 250.0, 250.0, 250.0, 250.0, 50.0, 50.0)  # the same physics, 4x cheaper
    rig = _rig(SimConfig(rates=quick))
    rng = np.random.default_rng(8)
    stroke = rig.truth.stroke
    pose_period = rig._div["pose"] / rig.cfg.rates.tick_hz
    for n in range(15):
        before = len(rig.overtravels)
        _command(rig, rng.uniform(stroke[:, 0], stroke[:, 1]), clear=True, seq=n % 250 + 1)
        for _ in range(2000):
            rig.advance(pose_period)
            _sane(rig, 1e-3)
            if all(a.fault or a.in_position(rig.cfg.servo) for a in rig.axes):
                break
        rig.advance(pose_period)
        _sane(rig)
        assert len(rig.overtravels) - before <= 1
    assert len(rig.overtravels) >= 10
    assert sum(v for (what, _), v in rig.counts.items() if what == "overtravel") == len(
        rig.overtravels
    )
