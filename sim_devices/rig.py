"""The simulated rig: the true robot and device, their sensors, dSPACE-like boards streaming CAN
frames, servo axes taking commands, and the LVDT panel meter on a pty.

Time advances in ticks of the rig's clock (1 kHz by default); when the host is late the rig
catches up, producing every frame that was due, so streams keep their rates and sequence numbers
over any span. The servo axes and the counters advance every tick; the true pose (forward
kinematics of the true robot) and the device's readings follow at `pose_hz` (250 Hz): while the
robot moves they lag by at most 4 ms, at rest they are exact. Frames are encoded through the
shared DBC. The true geometry lives here and is never sent anywhere.

Not simulated: CAN arbitration, bus load limits and error frames (a virtual or socketcand bus
carries any rate), electrical noise on the wires, the boards' own clocks drifting.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
from collections.abc import Sequence
from typing import Protocol

import can
import numpy as np

from calib import Geometry, device_readings, forward_kinematics, inverse_kinematics
from drivers.clock import Clock
from drivers.conversions import format_panel_line
from drivers.dbc import load_database
from sim_devices import servo
from sim_devices.faults import Fault, FaultSet
from sim_devices.pty_meter import PtyPort
from sim_devices.sensors import SensorModel, inclinometer_code, lvdt_reading

log = logging.getLogger(__name__)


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
    """Board settings: quadrature counters and the ADC (defaults from the rig's sensor table)."""

    encoder_lines: int = 625
    encoder_quadrature: int = 4
    lead_m: float = 0.010
    encoder_bits: int = 32
    encoder_start_counts: int = 0
    rotary_lines: int = 32000
    rotary_quadrature: int = 4
    rotary_bits: int = 24
    rotary_start_counts: int = 0
    incl_bias_v: tuple[float, float] = (0.0, 0.0)
    lvdt_analog_v_per_m: float = 5.0 / 0.0127  # the meter's analog out, +/-5 V over +/-12.7 mm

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


class SimRig:
    """The simulated rig; `run` streams until cancelled."""

    def __init__(self, nominal: Geometry, truth: Geometry, config: SimConfig, clock: Clock) -> None:
        self.nominal, self.truth, self.cfg, self.clock = nominal, truth, config, clock
        self.rng = np.random.default_rng(config.seed + 1_000_003)
        self.faults = FaultSet(list(config.faults))
        home = np.array([0.0, 0.0, nominal.L0, 0.0, 0.0, 0.0])
        lam0 = inverse_kinematics(nominal, home[None])[0]
        self.axes = [servo.ServoState(target=float(x), ref=float(x)) for x in lam0]
        self.pose = home.copy()
        self._pose_sliders = np.full(6, np.nan)
        self._readings = (0.0, 0.0, 0.0)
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
        self._incl_models = [
            dataclasses.replace(config.sensors, incl_bias=v) for v in b.incl_bias_v
        ]
        self.meter: PtyPort | None = None
        self._update_pose()  # the true pose before the first frame
        self._start = clock.now()
        self.frames_sent = 0
        self.commands_received = 0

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
        st = self.axes[axis]
        if sig["CLEAR_FAULT"] and not self.faults.find("servo", "servo", self.t, axis):
            self._latched[axis] = False
            st = dataclasses.replace(st, fault=False)
        st = dataclasses.replace(st, enabled=bool(sig["ENABLE"]))
        self._cmd_seq[axis] = int(sig["SEQ"])
        if abs(float(sig["TARGET"]) - st.target) > 1e-7:  # more than the command's resolution
            st = servo.retarget(st, float(sig["TARGET"]), self.cfg.servo, self.rng)
        self.axes[axis] = st

    def on_transport_down(self, detail: str, t_clock: float, t_host: float) -> None:
        log.error("rig lost its bus: %s", detail)

    # -- physics -------------------------------------------------------------------------------
    def sliders(self) -> np.ndarray:
        return np.array([a.position for a in self.axes])

    def _update_pose(self) -> None:
        lam = self.sliders()
        if np.all(np.abs(lam - self._pose_sliders) < 1e-10):
            return
        fk = forward_kinematics(self.truth, lam[None], self.pose[None])
        if not fk.converged[0]:
            log.error("true robot cannot assemble at sliders %s: holding the last pose", lam)
            return
        self.pose = fk.poses[0]
        self._pose_sliders = lam
        L, a, b = device_readings(self.truth, self.pose[None, :3])
        self._readings = (float(L[0]), float(a[0]), float(b[0]))

    # -- frames --------------------------------------------------------------------------------
    def _next_seq(self, key: str) -> int:
        s = (self._seq.get(key, -1) + 1) % 256
        self._seq[key] = s
        return s

    def _raw(self, board: str, ch: int, value: int) -> int:
        """Apply a stuck fault: the channel repeats its last raw value."""
        key = (board, ch)
        if self.faults.find("stuck", board, self.t, ch) and key in self._stuck:
            return self._stuck[key]
        self._stuck[key] = value
        return value

    def _dropped(self, board: str) -> bool:
        t = self.t
        if self.faults.find("silence", "bus", t) or self.faults.find("disconnect", board, t):
            return True
        f = self.faults.find("drop", board, t)
        return f is not None and self.rng.random() < f.probability

    def _noise(self, board: str, ch: int) -> float:
        f = self.faults.find("noise", board, self.t, ch)
        return float(self.rng.normal(0.0, f.magnitude)) if f else 0.0

    def _frame(self, spec, signals: dict, seq_key: str, out: list[can.Message]) -> None:
        signals["SEQ"] = self._next_seq(seq_key)
        out.append(
            can.Message(
                arbitration_id=spec.frame_id,
                data=spec.encode(signals, scaling=False, strict=False),
                is_extended_id=False,
                timestamp=self.t,
            )
        )

    def _tick(self, dt: float, out: list[can.Message]) -> None:
        self.t += dt
        self.ticks += 1
        p = self.cfg.servo
        for i, st in enumerate(self.axes):
            fault_now = self.faults.find("servo", "servo", self.t, i) is not None
            if fault_now:
                self._latched[i] = True
            if self._latched[i] != st.fault:
                st = dataclasses.replace(st, fault=self._latched[i])
            self.axes[i] = servo.step(st, dt, p)
        b, s, k = self.cfg.boards, self.cfg.sensors, self.ticks
        if k % self._div["pose"] == 0:
            self._update_pose()
        if k % self._div["encoder"] == 0:
            lam = self.sliders()
            for i, spec in enumerate(self._enc):
                seq_drop = self._dropped("encoder")
                x = lam[i] + self.rng.normal(0.0, s.slider_jitter) + self._noise("encoder", i)
                count = round(x / b.metres_per_count) + b.encoder_start_counts
                raw = self._raw("encoder", i, count % (1 << b.encoder_bits))
                if seq_drop:
                    self._next_seq(f"enc{i}")
                    continue
                self._frame(spec, {"COUNT": raw, "FAULT": 0}, f"enc{i}", out)
        if k % self._div["rotary"] == 0:
            phi = self.pose[5] + self._noise("rotary", 0)
            count = round(phi / b.rad_per_count) + b.rotary_start_counts
            raw = self._raw("rotary", 0, count % (1 << b.rotary_bits))
            if self._dropped("rotary"):
                self._next_seq("rot")
            else:
                self._frame(self._rot, {"COUNT": raw, "FAULT": 0}, "rot", out)
        if k % self._div["adc"] == 0:
            L, alpha, beta = self._readings
            codes = []
            for ch, (angle, model) in enumerate(zip((alpha, beta), self._incl_models, strict=True)):
                code = int(
                    inclinometer_code(np.array(angle + self._noise("adc", ch)), model, self.rng)
                )
                codes.append(self._raw("adc", ch, code))
            half = 2 ** (s.adc_bits - 1)
            analog = (
                L + self.rng.normal(0.0, s.lvdt_noise) + self._noise("adc", 2)
            ) * b.lvdt_analog_v_per_m
            lv = self._raw("adc", 2, int(np.clip(np.round(analog / s.adc_lsb), -half, half - 1)))
            over = int(any(abs(c) >= half - 1 for c in codes))
            if self._dropped("adc"):
                self._next_seq("adc")
            else:
                self._frame(
                    self._adc,
                    {
                        "CH1": codes[0],
                        "CH2": codes[1],
                        "CH3": int(lv),
                        "FAULT": 0,
                        "OVERRANGE": over,
                    },
                    "adc",
                    out,
                )
        if k % self._div["servo"] == 0:
            for i, (spec, st) in enumerate(zip(self._status, self.axes, strict=True)):
                if self._dropped("servo"):
                    self._next_seq(f"servo{i}")
                    continue
                moving = int(abs(st.ref_vel) > 0)
                sig = {
                    "ACTUAL": round(st.position * 1e7),
                    "IN_POSITION": int(st.in_position(p)),
                    "FAULT": int(st.fault),
                    "ENABLED": int(st.enabled),
                    "MOVING": moving,
                    "CMD_SEQ": self._cmd_seq[i],
                }
                self._frame(spec, sig, f"servo{i}", out)
        if k % self._div["meter"] == 0 and self.meter is not None:
            self._meter_tick()

    def _meter_tick(self) -> None:
        assert self.meter is not None
        t = self.t
        if self.faults.find("disconnect", "meter", t):
            if self.meter.connected:
                self.meter.close()
            return
        if not self.meter.connected:
            self.meter.open()
        L = float(
            lvdt_reading(
                np.array(self._readings[0] + self._noise("meter", 0)), self.cfg.sensors, self.rng
            )
        )
        line = format_panel_line(L, digit=self.cfg.sensors.lvdt_digit).encode("ascii")
        f = self.faults.find("garble", "meter", t)
        if f and self.rng.random() < f.probability:
            line = bytes(self.rng.integers(33, 127, len(line) - 2, dtype=np.uint8)) + b"\r\n"
        f = self.faults.find("partial", "meter", t)
        if f and self.rng.random() < f.probability:
            line = line[: int(self.rng.integers(1, len(line) - 2))]
        self.meter.write(line)

    # -- running -------------------------------------------------------------------------------
    async def run(self, port: FramePort, meter: PtyPort | None = None) -> None:
        """Stream frames into `port` (and lines into `meter`) until cancelled."""
        self.meter = meter
        if meter is not None and not meter.connected:
            meter.open()
        port.subscribe(list(self._cmd), self)
        dt = 1.0 / self.cfg.rates.tick_hz
        self._start = self.clock.now() - self.t
        try:
            while True:
                now = self.clock.now() - self._start
                out: list[can.Message] = []
                n = 0
                while self.t + dt <= now and n < 200:
                    self._tick(dt, out)
                    n += 1
                if n == 200:  # the host cannot keep up: drop the backlog rather than spiral
                    log.warning("simulated rig fell behind by %.3f s of clock time", now - self.t)
                    self._start += now - self.t
                if out:
                    port.send_many(out)
                    self.frames_sent += len(out)
                await self.clock.sleep(dt)
        finally:
            if meter is not None:
                meter.close()

    def now(self) -> float:
        """The rig's time that corresponds to the clock's now (the rig's own `t` may lag it by
        the ticks it has not caught up with yet)."""
        return self.clock.now() - self._start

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
