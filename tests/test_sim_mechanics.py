"""The mechanics of the simulated rig: servo in-position, slider strokes, the measurement device's
end stops, and rig-file settings that configure the simulated boards and sensors.

Servo dynamics are tested through the pure functions (`servo.retarget`, `servo.step`); the rig
through `SimRig.on_frame` and `SimRig.advance` (commands in, frames out, no bus); the settings
through `daq.rig_runtime.connect` on the stepped clock, with the real drivers built from the
rig file reading the in-process simulator.
"""

from __future__ import annotations

import asyncio
import logging
import math
import tomllib

import can
import numpy as np
import pytest

from calib import hexaslide, inverse_kinematics
from calib.workspace import link_tilts
from daq.rig_runtime import connect
from daq.rigfile import rig_from_dict
from daq.simulated import sim_config
from drivers.clock import ScaledClock
from drivers.dbc import load_database
from drivers.stepped import SteppedLoop
from sim_devices import ErrorModel, limits, servo, true_geometry
from sim_devices.rig import Rates, SimConfig, SimRig
from tests.conftest import ROOT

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
    (the clip at 3 sigma takes 0.25 % off it), and a new target restarts the dwell."""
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


# -- rig-file settings reach the simulator -------------------------------------------------------

EXAMPLES = ROOT / "examples"


def _rig_file(settings: dict | None = None, noise: dict | None = None):
    """examples/rig.toml on the stepped clock, with device settings and [sim.noise] changed."""
    doc = tomllib.loads((EXAMPLES / "rig.toml").read_text())
    doc["sim"]["speed"] = "max"
    for device, changes in (settings or {}).items():
        doc["devices"][device]["settings"].update(changes)
    doc["sim"]["noise"].update(noise or {})
    return rig_from_dict(doc, EXAMPLES / "rig.toml", EXAMPLES)


def _run(rig, main):
    async def go():
        conn = await connect(rig)
        try:
            return await main(conn)
        finally:
            await conn.close()

    with asyncio.Runner(loop_factory=SteppedLoop) as runner:
        return runner.run(go())


async def _at_rest(conn) -> tuple[dict, tuple[float, float, float]]:
    """After 0.5 s at home: the latest reading of every channel, and the true (L, alpha, beta)."""
    await conn.clock.sleep(0.5)
    out = {(n, ch): d.latest(ch) for n, d in conn.drivers.items() for ch in d.channels}
    return out, conn.sim.rig._readings


@pytest.mark.parametrize(
    "change",
    [
        {"scale_v_per_g": 8.0},
        {"scale_v_per_g": {"alpha": 9.0, "beta": 11.0}},
        {"range_v": 10.0},
        # 12 bits: the noise no longer moves the code, which would read as a stuck channel
        {"adc_bits": 12, "stuck_samples": 0},
    ],
    ids=["scale", "scale-per-axis", "range_v", "adc_bits"],
)
def test_inclinometer_settings_configure_the_simulated_sensor_and_adc(change) -> None:
    """A changed inclinometer setting: the raw code is S sin(angle) over the ADC step of the new
    settings, and the driver's angles stay true to within half a step and 4 sigma of the noise,
    at home, where both angles exceed 10 mrad."""
    rig = _rig_file({"inclinometer": change})
    got, (_, alpha, beta) = _run(rig, _at_rest)
    s = rig.spec.devices["inclinometer"].settings
    bits, range_v = s.get("adc_bits", 16), s.get("range_v", 5.0)
    lsb = 2 * range_v / 2**bits
    scale = s["scale_v_per_g"]
    for ch, truth in (("alpha", alpha), ("beta", beta)):
        assert abs(truth) > 0.01
        sv = scale[ch] if isinstance(scale, dict) else scale
        r = got[("inclinometer", ch)]
        assert r.valid and abs(r.raw - sv * math.sin(truth) / lsb) <= 0.5 + 4 * 100e-6 / lsb
        tol = (0.5 * lsb + 4 * 100e-6) / (sv * math.cos(truth))
        assert abs(r.value - truth) <= tol, (ch, r.value, truth, tol)


@pytest.mark.parametrize(
    "change",
    [{"volts_per_m": 200.0}, {"range_v": 10.0}, {"adc_bits": 12}],
    ids=["volts_per_m", "range_v", "adc_bits"],
)
def test_lvdt_analog_settings_configure_the_simulated_meter_output(change) -> None:
    """A changed setting of the LVDT's analog output: CH3's code is L volts_per_m over the ADC
    step of the new settings, and the driver's length stays true to within half a step and 4
    sigma of the LVDT's noise, at home, where L exceeds 1 mm."""
    rig = _rig_file({"lvdt_analog": change})
    got, (length, _, _) = _run(rig, _at_rest)
    s = rig.spec.devices["lvdt_analog"].settings
    bits, range_v = s.get("adc_bits", 16), s.get("range_v", 5.0)
    lsb = 2 * range_v / 2**bits
    vpm = s["volts_per_m"]
    assert abs(length) > 1e-3
    r = got[("lvdt_analog", "lvdt_analog")]
    assert r.valid and abs(r.raw - length * vpm / lsb) <= 0.5 + 4 * 2e-6 * vpm / lsb
    assert abs(r.value - length) <= 0.5 * lsb / vpm + 4 * 2e-6


@pytest.mark.parametrize("sigma", [0.0, 200e-6])
def test_servo_error_reaches_the_servo_control_error(sigma) -> None:
    """[sim.noise] servo_error is the servos' control error: after a move of 2 mm on every axis
    and 2 s at rest, the axes' reported positions are within 1 um of their targets with 0, and
    spread by more than 30 um (but within the clip at 3 sigma plus the window) with 200 um."""
    rig = _rig_file(noise={"servo_error": sigma})
    assert sim_config(rig).servo.control_error == sigma

    async def main(conn):
        servo = conn.drivers["servo"]
        await conn.clock.sleep(0.3)
        targets = [servo.latest(ch).value + 0.002 for ch in servo.channels]
        servo.command(targets)
        await conn.clock.sleep(2.0)
        assert servo.in_position()
        return np.array([servo.latest(ch).value for ch in servo.channels]) - targets

    off = np.abs(_run(rig, main))
    if sigma == 0.0:
        assert off.max() < 1e-6
    else:
        assert 30e-6 < off.max() <= 3 * sigma + 10e-6


def test_phi_noise_reaches_the_rotary_encoder() -> None:
    """[sim.noise] phi_noise = 1 mrad: the rotary readings at rest scatter with a standard
    deviation within 15 % of 1 mrad (at least 450 samples); by default they scatter by less than
    one count (49 urad)."""

    async def spread(conn) -> float:
        rotary = conn.drivers["rotary"]
        q = rotary.subscribe()
        await conn.clock.sleep(0.6)
        values = []
        while not q.empty():
            r = q.get_nowait()
            if r.valid and r.t_clock > 0.1:
                values.append(r.value)
        assert len(values) >= 450
        return float(np.std(values))

    assert _run(_rig_file(noise={"phi_noise": 1e-3}), spread) == pytest.approx(1e-3, rel=0.15)
    assert _run(_rig_file(), spread) < 2 * math.pi / 128000


def test_default_settings_give_the_default_simulator() -> None:
    """examples/rig.toml's settings are the simulator's defaults: the same boards, sensors and
    servo parameters as SimConfig() (apart from the rig file's own seed and rates)."""
    cfg = sim_config(_rig_file())
    d = SimConfig()
    assert (cfg.boards, cfg.sensors, cfg.servo) == (d.boards, d.sensors, d.servo)
    assert cfg.u_joint_limit_deg == limits.DEFAULT_U_JOINT_LIMIT_DEG
