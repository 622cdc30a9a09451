"""The simulated rig: the true robot and device, their sensors, dSPACE-like boards streaming CAN
frames, servo axes taking commands, and the LVDT panel meter on a pty.

Time advances in ticks of the rig's clock (1 kHz by default); when the host is late the rig
catches up, producing every frame that was due, so streams keep their rates and sequence numbers
over any span, and every frame carries the host's wall time of its tick (as a CAN interface
stamps what it receives), so a driver can tell when a late frame was taken. The servo axes and
the counters advance every tick; the true pose (forward kinematics of the true robot) and the
device's readings follow at `pose_hz` (250 Hz): while the robot moves they lag by at most 4 ms
and are first-order between exact solutions (`PoseTracker`), at rest they are exact. Frames are
encoded through the shared DBC. The true geometry lives here and is never sent anywhere.

Mechanical limits (`sim_devices.limits`): a servo target outside its slider's stroke is refused -
the axis stays where it is and latches a servo fault, cleared by CLEAR_FAULT like an injected
one. Past an end stop of the measurement device (the LVDT's range, a U joint's tilt limit), or
where the true robot cannot assemble, the rig overtravels: every axis trips (a latched servo
fault) and is put back where it stood at the last pose update inside the limits (at most one
pose period of travel, 200 um at full speed), so the true pose never leaves them (near an end
stop the pose follows the sliders exactly, not to first order, so that the stop is judged on
the exact pose); each overtravel is logged once with the true pose and kept in `overtravels`.
The ADC's channels have the settings of the drivers that read them: CH1, CH2 those of the
inclinometer (`SensorModel`, per-axis scale and bias in `Boards`), CH3 those of the LVDT's
analog output (`Boards`).

Not simulated: CAN arbitration, bus load limits and error frames (a virtual or socketcand bus
carries any rate), electrical noise on the wires, the boards' own clocks drifting.
"""

from __future__ import annotations

import asyncio
import collections
import copy
import dataclasses
import logging
import math
from collections.abc import Sequence
from typing import Protocol

import can
import numpy as np

from calib import Geometry, inverse_kinematics
from drivers.clock import Clock, wall_map
from drivers.conversions import format_panel_line
from drivers.dbc import load_database
from sim_devices import effects, limits, servo
from sim_devices.faults import Fault, FaultSet
from sim_devices.pose_tracker import PoseTracker
from sim_devices.pty_meter import PtyPort
from sim_devices.sensors import (
    G_INCLINOMETER,
    SensorModel,
    adc_code,
    inclinometer_code,
    lvdt_reading,
)

log = logging.getLogger(__name__)


# s: ticks due within this of the clock's now are due (a clock that jumps to the tick's time can
# land a rounding error short of it, and would otherwise be asked for ever to wait for nothing)
TIME_EPS = 1e-9
# s of rig time: while a servo reference moves, the device's signals with effects are solved at
# most this often (`SimRig._device_signals`)
MOVING_SOLVE = 0.1
# m or rad: at rest the legs' effects are evaluated again when the pose has moved more than this
# since they were (`SimRig._leg_offsets`)
LEG_POSE_TOL = 1e-9
METER_LINES_KEPT = 10_000  # meter lines remembered with their byte counts (for tests to read)


class FramePort(Protocol):
    """Where the rig's frames go and the host's commands come from."""

    def send_many(self, msgs: Sequence[can.Message]) -> None: ...

    def subscribe(self, ids: list[int] | None, handler: object) -> None: ...


@dataclasses.dataclass(frozen=True)
class Rates:
    """Stream rates (Hz); each must divide tick_hz."""

    tick_hz: float = 1000.0
    pose_hz: float = 250.0
    encoder_hz: float = 1000.0
    rotary_hz: float = 1000.0
    adc_hz: float = 1000.0
    servo_hz: float = 100.0
    meter_hz: float = 50.0

    def divisor(self, hz: float) -> int:
        k = self.tick_hz / hz
        if hz <= 0 or abs(k - round(k)) > 1e-9:
            raise ValueError(f"stream rate {hz} Hz does not divide the tick rate {self.tick_hz} Hz")
        return round(k)


@dataclasses.dataclass(frozen=True)
class Boards:
    """Board settings: quadrature counters and the ADC (defaults from the rig's sensor table).

    incl_scale_v_per_g and incl_bias_v: the inclinometer's two axes (CH1, CH2), in place of the
    `SensorModel`'s single figures; lvdt_*: the LVDT meter's analog output on CH3 and the ADC
    channel's resolution and input range."""

    encoder_lines: int = 625
    encoder_quadrature: int = 4
    lead_m: float = 0.010
    encoder_bits: int = 32
    encoder_start_counts: int = 0
    rotary_lines: int = 32000
    rotary_quadrature: int = 4
    rotary_bits: int = 24
    rotary_start_counts: int = 0
    incl_scale_v_per_g: tuple[float, float] = (G_INCLINOMETER, G_INCLINOMETER)
    incl_bias_v: tuple[float, float] = (0.0, 0.0)
    lvdt_analog_v_per_m: float = 5.0 / 0.0127  # the meter's analog out, +/-5 V over +/-12.7 mm
    lvdt_adc_bits: int = 16
    lvdt_adc_range_v: float = 5.0

    @property
    def metres_per_count(self) -> float:
        return self.lead_m / (self.encoder_lines * self.encoder_quadrature)

    @property
    def rad_per_count(self) -> float:
        return 2.0 * math.pi / (self.rotary_lines * self.rotary_quadrature)


@dataclasses.dataclass(frozen=True)
class SimConfig:
    seed: int = 1
    rates: Rates = dataclasses.field(default_factory=Rates)
    boards: Boards = dataclasses.field(default_factory=Boards)
    sensors: SensorModel = dataclasses.field(default_factory=SensorModel)
    servo: servo.ServoParams = dataclasses.field(default_factory=servo.ServoParams)
    faults: tuple[Fault, ...] = ()
    u_joint_limit_deg: float = limits.DEFAULT_U_JOINT_LIMIT_DEG
    # device-side and non-geometric effects (`sim_devices.effects`; none by default)
    effects: effects.Effects = dataclasses.field(default_factory=effects.Effects)


class SimRig:
    """The simulated rig; `run` streams until cancelled.

    `counts` tells what faults did, for tests to compare with what the drivers saw: frames
    ("dropped", key), ("silent", key) and ("duplicated", key) by sequence key (enc0..enc5, rot,
    adc, servo0..servo5), meter lines written, ("meter", "ok" | "garbled" | "partial"), servo
    targets refused outside the stroke, ("stroke", servoK), and overtravels by limit,
    ("overtravel", name) (names in `sim_devices.limits`); `meter_lines` the last METER_LINES_KEPT
    lines on the present pty, each with the byte count at its end (a long run stays flat);
    `overtravels` every overtravel as (rig time, limit name, true pose (6,) where the axes
    stopped).
    """

    CATCH_UP = 20  # ticks simulated at most before other tasks get a turn

    def __init__(
        self,
        nominal: Geometry,
        truth: Geometry,
        config: SimConfig,
        clock: Clock,
        *,
        max_lag: float = 1.0,
    ) -> None:
        """max_lag: clock seconds behind after which the backlog is given up (inf: never)."""
        self.nominal, self.truth, self.cfg, self.clock = nominal, truth, config, clock
        self.max_lag = max_lag
        self.rng = np.random.default_rng(config.seed + 1_000_003)
        self.faults = FaultSet(list(config.faults))
        home = np.array([0.0, 0.0, nominal.L0, 0.0, 0.0, 0.0])
        lam0 = inverse_kinematics(nominal, home[None])[0]
        self.axes = [servo.ServoState(target=float(x), ref=float(x)) for x in lam0]
        self.pose = home.copy()
        self.limits = limits.DeviceLimits.of(truth, config.u_joint_limit_deg)
        self._near = False  # whether the last pose was near an end stop
        self.overtravels: list[tuple[float, str, np.ndarray]] = []
        self.counts: collections.Counter[tuple[str, str]] = collections.Counter()
        self._ok_sliders = self.sliders()  # where the last pose inside the limits was
        self._tracker = PoseTracker(truth, home)
        self._readings = (0.0, 0.0, 0.0)
        # with effects: each axis's last move direction (backlash), what the encoder reads, and
        # the pose and rig time the device's signals were last computed at
        self._fx = config.effects
        self._approach = np.zeros(6)
        self._phi: float | None = None
        self._signals_at: tuple | None = None
        self._legs_at: tuple | None = None  # the pose, rig time and legs' effects last evaluated
        self.t = 0.0
        self.ticks = 0
        db = load_database()
        self._enc = [db.get_message_by_name(f"ENC_CH{i}") for i in range(1, 7)]
        self._rot = db.get_message_by_name("ROT_CH1")
        self._adc = db.get_message_by_name("ADC_FRAME")
        self._status = [db.get_message_by_name(f"SERVO_STATUS{i}") for i in range(1, 7)]
        self._cmd = {db.get_message_by_name(f"SERVO_CMD{i}").frame_id: i - 1 for i in range(1, 7)}
        self._cmd_spec = {
            db.get_message_by_name(f"SERVO_CMD{i}").frame_id: db.get_message_by_name(
                f"SERVO_CMD{i}"
            )
            for i in range(1, 7)
        }
        self._seq: dict[str, int] = {}
        self._stuck: dict[tuple[str, int], int] = {}
        self._latched = [False] * 6
        self._cmd_seq = [0] * 6
        r = config.rates
        names = ("pose", "encoder", "rotary", "adc", "servo", "meter")
        self._div = {name: r.divisor(getattr(r, f"{name}_hz")) for name in names}
        b = config.boards
        self._incl_bias = np.array(b.incl_bias_v, dtype=float)
        self._incl_scale = np.array(b.incl_scale_v_per_g, dtype=float)
        self.meter: PtyPort | None = None
        self.meter_closed_at: float | None = None  # clock time
        self.meter_closed_t: float | None = None  # rig time
        self.command_t: float | None = None  # rig time of the last command received
        self._yield_io = False
        # a stepped clock waits for the line to reach the reader before time moves on
        self._expect_io = getattr(clock, "expect_io", None)
        self._update_pose()  # the true pose before the first frame
        start, self._near = limits.check(self.limits, self.pose, self._readings[0])
        if start is not None:
            log.warning("the true rig starts past an end stop: %s", start[1])
        self._start = clock.now()
        self._wall = wall_map(clock)
        self._stamp = self._wall.wall_of(self._start)
        self.frames_sent = 0
        self.commands_received = 0
        # lines on the present pty: (bytes written up to the end of the line, what it was)
        self.meter_lines: collections.deque[tuple[int, str]] = collections.deque(
            maxlen=METER_LINES_KEPT
        )
        self.skipped = 0.0
        self._warned_at = -math.inf
        self.truth_log: dict[int, tuple[np.ndarray, float, tuple[float, float, float]]] | None
        self.truth_log, self._truth_keep = None, 0

    # -- commands ------------------------------------------------------------------------------
    def on_frame(self, msg: can.Message, t_clock: float, t_host: float) -> None:
        axis = self._cmd.get(msg.arbitration_id)
        if axis is None:
            return
        try:
            sig = self._cmd_spec[msg.arbitration_id].decode(msg.data)
        except Exception as exc:
            log.warning("undecodable servo command %s: %s", msg.data.hex(), exc)
            return
        self.commands_received += 1
        self.command_t = self.t
        st = self.axes[axis]
        if sig["CLEAR_FAULT"] and not self.faults.find("servo", "servo", self.t, axis):
            self._latched[axis] = False
            st = dataclasses.replace(st, fault=False)
        st = dataclasses.replace(st, enabled=bool(sig["ENABLE"]))
        self._cmd_seq[axis] = int(sig["SEQ"])
        target = float(sig["TARGET"])
        if not limits.in_stroke(self.truth.stroke[axis], target):
            self.counts[("stroke", f"servo{axis}")] += 1
            if not self._latched[axis]:
                lo, hi = self.truth.stroke[axis]
                log.error(
                    "servo axis %d refused target %.6f m outside its stroke [%g, %g] m: "
                    "servo fault",
                    axis + 1,
                    target,
                    lo,
                    hi,
                )
            self._latched[axis] = True
            st = dataclasses.replace(st, fault=True)
        elif abs(target - st.target) > 1e-7:  # more than the command's resolution
            self._approach[axis] = math.copysign(1.0, target - st.target)
            st = servo.retarget(st, target, self.cfg.servo, self.rng)
        self.axes[axis] = st

    def on_transport_down(self, detail: str, t_clock: float, t_host: float) -> None:
        log.error("rig lost its bus: %s", detail)

    # -- physics -------------------------------------------------------------------------------
    def sliders(self) -> np.ndarray:
        return np.array([a.position for a in self.axes])

    def _joints(self, motor: np.ndarray, moving: bool = False) -> np.ndarray:
        """The joint values of the true robot's forward kinematics at these motor positions."""
        if not self._fx.active:
            return motor
        legs = self._leg_offsets(motor, moving) if self._fx.loads_legs else None
        return effects.robot_joints(
            motor[None], self._approach[None], np.array([self.t]), self._fx, legs
        )[0]

    def _leg_offsets(self, motor: np.ndarray, moving: bool) -> np.ndarray:
        """The legs' effects (`effects.leg_offsets`) at the last tracked pose: evaluated again
        whenever that pose has changed by more than LEG_POSE_TOL with the references at rest
        (the pose and they settle together in a few ticks, the effects changing by a few
        hundredths of the pose's change), and at most every MOVING_SOLVE s of rig time while a
        reference moves (nothing is measured in motion)."""
        pose = self._tracker.pose
        last = self._legs_at
        if last is not None:
            age = self.t - last[1]
            changed = np.max(np.abs(pose - last[0])) > LEG_POSE_TOL
            if (moving and age < MOVING_SOLVE) or not (moving or changed):
                return last[2]
        c = effects.carriage(motor[None], self._approach[None], self._fx)
        legs = effects.leg_offsets(self.truth, c, pose[None], self._fx)
        self._legs_at = (pose.copy(), self.t, legs)
        return legs

    def _device_signals(self, moving: bool = False) -> None:
        """With effects: the true pose with its thermal growth and what the device's sensors
        measure there (`sim_devices.effects`). Solved exactly whenever the tracked pose has
        changed with the references at rest (settling, sampling), and at least once a second
        (the drift is slow); while a reference moves, at most every MOVING_SOLVE s of rig time,
        the readings in between following the tracker's with the effects' part of the last
        solve (nothing is measured in motion, the settle detection only watches it end)."""
        if not self._fx.active:
            return
        pose = self._tracker.pose
        last = self._signals_at
        age = math.inf if last is None else self.t - last[1]
        same = last is not None and np.array_equal(last[0], pose)
        if age >= (MOVING_SOLVE if moving else 1.0) or not (same or moving):
            t = np.array([self.t])
            grown = effects.platform_pose(pose[None], t, self._fx)[0]
            sig = effects.device_signals(self.truth, grown[None], t, self._fx)
            readings = (float(sig.lvdt[0]), float(sig.alpha[0]), float(sig.beta[0]))
            base = np.array(self._tracker.readings)
            last = (pose.copy(), self.t, grown, readings, float(sig.phi[0]), base)
            self._signals_at = last
        elif not same:  # moving: the tracker's readings plus the effects' part of the last solve
            t = np.array([self.t])
            self.pose = effects.platform_pose(pose[None], t, self._fx)[0]
            r = np.array(self._tracker.readings) + (np.array(last[3]) - last[5])
            self._readings = (float(r[0]), float(r[1]), float(r[2]))
            self._phi = float(pose[5] + (last[4] - last[0][5]))
            return
        self.pose, self._readings, self._phi = last[2].copy(), last[3], last[4]

    def _update_pose(self) -> None:
        """The true pose at the sliders, unless that is past a limit (an overtravel)."""
        lam = self.sliders()
        moving = any(a.ref_vel != 0.0 or a.ref != a.target for a in self.axes)
        # near an end stop the pose follows the sliders exactly (a solve whenever they have moved
        # 10 um), so that a stop is judged on the exact pose
        if not self._tracker.update(self._joints(lam, moving), moving and not self._near):
            self._overtravel(limits.ASSEMBLY, "the true robot cannot assemble at these sliders")
            return
        if not np.array_equal(lam, self._ok_sliders):  # the rig moved: is it past a stop?
            hit, self._near = limits.check(
                self.limits, self._tracker.pose, self._tracker.readings[0]
            )
            if hit is not None:
                self._overtravel(*hit)
                return
        self.pose = self._tracker.pose
        self._readings = self._tracker.readings
        self._device_signals(moving)
        self._ok_sliders = lam

    def _overtravel(self, name: str, what: str) -> None:
        """Every axis trips and stands where the last pose inside the limits was."""
        for i, st in enumerate(self.axes):
            self._latched[i] = True
            self.axes[i] = servo.hold(st, float(self._ok_sliders[i]))
        if self._tracker.update(self._joints(self.sliders()), False):
            self.pose = self._tracker.pose
            self._readings = self._tracker.readings
            self._signals_at = None
            self._device_signals()
        self._ok_sliders = self.sliders()
        pose = self.pose.copy()
        self.overtravels.append((self.t, name, pose))
        self.counts[("overtravel", name)] += 1
        log.error(
            "overtravel at rig time %.3f s: %s; every servo axis stopped with a fault, true pose "
            "x y z = %.2f %.2f %.2f mm, psi theta phi = %.3f %.3f %.3f deg",
            self.t,
            what,
            *(pose[:3] * 1e3),
            *np.degrees(pose[3:]),
        )

    # -- frames --------------------------------------------------------------------------------
    def _next_seq(self, key: str) -> int:
        s = (self._seq.get(key, -1) + 1) % 256
        self._seq[key] = s
        return s

    def _raw(self, board: str, ch: int, value: int) -> int:
        """Apply a stuck fault: the channel repeats its last raw value."""
        key = (board, ch)
        if key in self._stuck and self.faults.find("stuck", board, self.t, ch):
            return self._stuck[key]
        self._stuck[key] = value
        return value

    def _dropped(self, board: str, key: str) -> bool:
        """Whether this frame of `board` (sequence key `key`) is lost; counted in `counts`."""
        t = self.t
        if self.faults.find("silence", "bus", t) or self.faults.find("disconnect", board, t):
            self.counts[("silent", key)] += 1
            return True
        f = self.faults.find("drop", board, t)
        if f is not None and self.rng.random() < f.probability:
            self.counts[("dropped", key)] += 1
            return True
        return False

    def _extra(self, board: str, ch: int) -> float:
        """Noise and offset faults on a channel's true value (SI units)."""
        x = 0.0
        f = self.faults.find("noise", board, self.t, ch)
        if f is not None:
            x += float(self.rng.normal(0.0, f.magnitude))
        f = self.faults.find("offset", board, self.t, ch)
        if f is not None:
            x += f.magnitude
        return x

    def _frame(self, spec, signals: dict, key: str, board: str, out: list[can.Message]) -> None:
        """One frame of `board`, unless a fault loses it (its sequence number is used up all the
        same); a duplicate fault sends it twice."""
        signals["SEQ"] = self._next_seq(key)
        if self._dropped(board, key):
            return
        msg = can.Message(
            arbitration_id=spec.frame_id,
            data=spec.encode(signals, scaling=False, strict=False),
            is_extended_id=False,
            timestamp=self._stamp,
        )
        out.append(msg)
        f = self.faults.find("duplicate", board, self.t)
        if f is not None and self.rng.random() < f.probability:
            self.counts[("duplicated", key)] += 1
            out.append(copy.copy(msg))

    def _step_servos(self, dt: float) -> None:
        p = self.cfg.servo
        for i, st in enumerate(self.axes):
            if self.faults.find("servo", "servo", self.t, i) is not None:
                self._latched[i] = True
            if self._latched[i] != st.fault:
                st = dataclasses.replace(st, fault=self._latched[i])
            self.axes[i] = servo.step(st, dt, p)

    def _encoder_frames(self, out: list[can.Message]) -> None:
        b, s = self.cfg.boards, self.cfg.sensors
        x = self.sliders() + self.rng.normal(0.0, s.slider_jitter, len(self.axes))
        span = 1 << b.encoder_bits
        for i, spec in enumerate(self._enc):
            count = round((x[i] + self._extra("encoder", i)) / b.metres_per_count)
            raw = self._raw("encoder", i, (count + b.encoder_start_counts) % span)
            self._frame(spec, {"COUNT": raw, "FAULT": 0}, f"enc{i}", "encoder", out)

    def _rotary_frame(self, out: list[can.Message]) -> None:
        b, s = self.cfg.boards, self.cfg.sensors
        phi = (self.pose[5] if self._phi is None else self._phi) + self._extra("rotary", 0)
        if s.phi_noise:  # drawn only when asked for: the other draws stay as they were
            phi += float(self.rng.normal(0.0, s.phi_noise))
        count = round(phi / b.rad_per_count) + b.rotary_start_counts
        raw = self._raw("rotary", 0, count % (1 << b.rotary_bits))
        self._frame(self._rot, {"COUNT": raw, "FAULT": 0}, "rot", "rotary", out)

    def _adc_frame(self, out: list[can.Message]) -> None:
        """CH1, CH2: the inclinometer's axes; CH3: the LVDT meter's analog output. OVERRANGE is
        set when CH1 or CH2 sits at either end of the ADC's range (CH3's clipping shows in its
        code)."""
        b, s = self.cfg.boards, self.cfg.sensors
        L, alpha, beta = self._readings
        angles = np.array([alpha + self._extra("adc", 0), beta + self._extra("adc", 1)])
        codes = inclinometer_code(angles, s, self.rng, bias=self._incl_bias, scale=self._incl_scale)
        half = 1 << (s.adc_bits - 1)
        length = L + self.rng.normal(0.0, s.lvdt_noise) + self._extra("adc", 2)
        analog = adc_code(length * b.lvdt_analog_v_per_m, b.lvdt_adc_bits, b.lvdt_adc_range_v)
        raw = [
            self._raw("adc", 0, int(codes[0])),
            self._raw("adc", 1, int(codes[1])),
            self._raw("adc", 2, analog),
        ]
        over = int(any(not -half < c < half - 1 for c in raw[:2]))  # the inclinometer's
        sig = {"CH1": raw[0], "CH2": raw[1], "CH3": raw[2], "FAULT": 0, "OVERRANGE": over}
        self._frame(self._adc, sig, "adc", "adc", out)

    def _servo_frames(self, out: list[can.Message]) -> None:
        p = self.cfg.servo
        for i, (spec, st) in enumerate(zip(self._status, self.axes, strict=True)):
            sig = {
                "ACTUAL": round(st.position * 1e7),
                "IN_POSITION": int(st.in_position(p)),
                "FAULT": int(st.fault),
                "ENABLED": int(st.enabled),
                "MOVING": int(abs(st.ref_vel) > 0),
                "CMD_SEQ": self._cmd_seq[i],
            }
            self._frame(spec, sig, f"servo{i}", "servo", out)

    def _tick(self, dt: float, out: list[can.Message]) -> None:
        self.t += dt
        self.ticks += 1
        self._stamp = self._wall.wall_of(self._start + self.t)
        self._step_servos(dt)
        k = self.ticks
        if k % self._div["pose"] == 0:
            self._update_pose()
        if self.truth_log is not None:
            self.truth_log[k] = (self.sliders(), float(self.pose[5]), self._readings)
            self.truth_log.pop(k - self._truth_keep, None)
        if k % self._div["encoder"] == 0:
            self._encoder_frames(out)
        if k % self._div["rotary"] == 0:
            self._rotary_frame(out)
        if k % self._div["adc"] == 0:
            self._adc_frame(out)
        if k % self._div["servo"] == 0:
            self._servo_frames(out)
        if k % self._div["meter"] == 0 and self.meter is not None:
            self._meter_tick()

    def _meter_line(self) -> tuple[bytes, str]:
        """The meter's next line and what a fault made of it ('ok', 'garbled', 'partial')."""
        t = self.t
        L = float(
            lvdt_reading(
                np.array(self._readings[0] + self._extra("meter", 0)), self.cfg.sensors, self.rng
            )
        )
        line = format_panel_line(L, digit=self.cfg.sensors.lvdt_digit).encode("ascii")
        kind = "ok"
        f = self.faults.find("garble", "meter", t)
        if f and self.rng.random() < f.probability:
            line = bytes(self.rng.integers(33, 127, len(line) - 2, dtype=np.uint8)) + b"\r\n"
            kind = "garbled"
        f = self.faults.find("partial", "meter", t)
        if f and self.rng.random() < f.probability:
            line = line[: int(self.rng.integers(1, len(line) - 2))]
            kind = "partial"
        return line, kind

    def _meter_tick(self) -> None:
        assert self.meter is not None
        if self.faults.find("disconnect", "meter", self.t):
            if self.meter.connected:
                self.meter.close()
                self.meter_closed_at, self.meter_closed_t = self.clock.now(), self.t
                self._yield_io = True
            return
        if not self.meter.connected:
            self.meter.open()
            self.meter_lines.clear()
            self._yield_io = True
        line, kind = self._meter_line()
        if self.meter.write(line):
            self.counts[("meter", kind)] += 1
            self.meter_lines.append((self.meter.bytes_written, kind))
            if self._expect_io is not None:
                self._expect_io()

    # -- running -------------------------------------------------------------------------------
    def _skip_backlog(self, behind: float) -> None:
        """Give up `behind` clock seconds that the host could not simulate in time (their frames
        are never produced); warn once per 10 s of clock time with the total."""
        self._start += behind
        self.skipped += behind
        now = self.clock.now()
        if now - self._warned_at >= 10.0:
            log.warning(
                "simulated rig fell behind: %.3f s of clock time not simulated so far",
                self.skipped,
            )
            self._warned_at = now

    async def run(self, port: FramePort, meter: PtyPort | None = None) -> None:
        """Stream frames into `port` (and lines into `meter`) until cancelled.

        Each tick's frames carry the host's wall time of that tick (as a CAN interface stamps a
        frame when it arrives), also when they are produced late. A rig that is late catches up
        CATCH_UP ticks at a time, letting other tasks run in between; more than `max_lag` clock
        seconds behind, it gives the backlog up rather than spiral. When the meter's pty goes
        away or comes back, the rig stops catching up and lets the loop poll its descriptors
        first, so that a client sees it at the rig time it happened.
        """
        self.meter = meter
        if meter is not None and not meter.connected:
            meter.open()
        port.subscribe(list(self._cmd), self)
        dt = 1.0 / self.cfg.rates.tick_hz
        self._start = self.clock.now() - self.t
        try:
            while True:
                clock_now = self.clock.now()
                now = clock_now - self._start
                if now - self.t > self.max_lag:
                    self._skip_backlog(now - self.t)
                    now = clock_now - self._start
                out: list[can.Message] = []
                n = 0
                now += TIME_EPS  # a tick due at now, up to rounding, is due
                while self.t + dt <= now and n < self.CATCH_UP and not self._yield_io:
                    self._tick(dt, out)
                    n += 1
                if out:
                    port.send_many(out)
                    self.frames_sent += len(out)
                if self._yield_io:
                    self._yield_io = False
                    await asyncio.sleep(1e-4)  # a timer, not a turn: descriptors are polled first
                elif self.t + dt <= now:
                    await asyncio.sleep(0)  # still late: let the frames be read, then go on
                else:
                    await self.clock.sleep(self.t + dt - now)
        finally:
            if meter is not None:
                meter.close()

    def now(self) -> float:
        """The rig's time that corresponds to the clock's now (the rig's own `t` may lag it by
        the ticks it has not caught up with yet)."""
        return self.clock.now() - self._start

    def advance(self, seconds: float) -> list[can.Message]:
        """Simulate `seconds` of rig time at once, apart from `run` and the clock (for tests and
        tools that command the rig through `on_frame`): the frames produced, in order."""
        dt = 1.0 / self.cfg.rates.tick_hz
        out: list[can.Message] = []
        for _ in range(round(seconds / dt)):
            self._tick(dt, out)
        return out

    def keep_truth(self, ticks: int) -> None:
        """From now on keep, for the last `ticks` ticks, what the sensors were measuring at each:
        `truth_log[tick] = (sliders, phi, (L, alpha, beta))` - for tests that compare a reading
        with the truth at the instant it was taken."""
        self.truth_log, self._truth_keep = {}, ticks

    def inject(self, fault: Fault) -> None:
        """Add a fault while running; start and duration are in rig time (see `now`)."""
        self.faults.inject(fault)


class BusPort:
    """A FramePort over any python-can bus (through the drivers' CanTransport)."""

    def __init__(self, transport) -> None:
        self.transport = transport

    def send_many(self, msgs: Sequence[can.Message]) -> None:
        for m in msgs:
            self.transport.send(m)

    def subscribe(self, ids: list[int] | None, handler: object) -> None:
        self.transport.subscribe(ids, handler)


async def run_forever(rig: SimRig, port: FramePort, meter: PtyPort | None) -> None:
    """Run the rig, logging (not hiding) whatever stops it."""
    try:
        await rig.run(port, meter)
    except asyncio.CancelledError:
        raise
    except Exception:
        log.exception("simulated rig stopped by an error")
        raise
