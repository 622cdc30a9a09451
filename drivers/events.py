"""Readings and health events: what every driver hands out.

A `Reading` is one converted value with its raw value and its timestamps; `valid` is False for
anything stale, faulty, out of range or unparsable, and such a value is never marked valid. Health
events are small typed records; each names the driver and the channel.

Times: `t_clock` is when this process received the sample (clock time), `t_host` the host's wall
time then. `t_source` is when the sample was taken at its source, in clock time: from the frame's
own timestamp where the transport carries one (a CAN interface's receive time, a socketcand
daemon's, a simulator's tick), else equal to `t_clock` (a serial line carries no timestamps).
Source time does not include the delivery lag of this host, so it is what rates and detection
latencies are measured in.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

Status = Literal["ok", "stale", "fault", "disconnected", "starting"]


@dataclasses.dataclass(frozen=True, slots=True)
class Reading:
    """One converted sample: value in SI units (m or rad), the raw value it came from."""

    driver: str
    channel: str
    value: float
    raw: int | str
    t_clock: float
    t_host: float
    valid: bool
    status: Status = "ok"
    t_source: float | None = None
    unit: str = ""  # the value's SI unit ("m", "rad"), set by the driver from its channel


@dataclasses.dataclass(frozen=True, slots=True)
class HealthEvent:
    """Base of health events: which driver and channel, when (clock and wall time); `t_source`
    is the source time of the sample that revealed it (None for events no sample revealed)."""

    driver: str
    channel: str
    t_clock: float
    t_host: float
    t_source: float | None = None

    @property
    def kind(self) -> str:
        return type(self).__name__


@dataclasses.dataclass(frozen=True, slots=True)
class Stale(HealthEvent):
    """No data for `periods` sample periods, counted from `silent_since`.

    Proven by a later frame of the same transport (`t_source` set, the frame's source time):
    `silent_since` is the source time of the channel's last sample (or the driver's start for a
    channel that never delivered), `until` the proving frame's. Seen by the watchdog on a
    transport that went quiet as a whole (`t_source` None): `silent_since` is the clock time of
    the last receipt (or of the driver's start, or of the end of a host stall), `until` the
    clock time until which the transport heard nothing, and `late` is how late the host ran the
    check that found it (clock s). Either way `until - silent_since` is the silence, above the
    limit."""

    periods: float = 0.0
    silent_since: float = 0.0
    until: float = 0.0
    late: float = 0.0


@dataclasses.dataclass(frozen=True, slots=True)
class SequenceGap(HealthEvent):
    """Frames were lost: the sequence counter jumped by more than one."""

    missed: int = 0


@dataclasses.dataclass(frozen=True, slots=True)
class DuplicateFrame(HealthEvent):
    """A frame repeated the previous frame's sequence number: dropped, not read as new data."""

    seq: int = 0


@dataclasses.dataclass(frozen=True, slots=True)
class ParseError(HealthEvent):
    """A frame or line that could not be converted; `partial` for a serial line cut short (no
    terminator before the next line, or a line too short to be a reading)."""

    text: str = ""
    partial: bool = False


@dataclasses.dataclass(frozen=True, slots=True)
class DeviceFault(HealthEvent):
    """The device reports a fault (fault bit, ADC over-range, servo fault) or a value beyond the
    sensor's range."""

    detail: str = ""


@dataclasses.dataclass(frozen=True, slots=True)
class StuckValue(HealthEvent):
    """The raw value did not change for `samples` samples while noise should move it."""

    samples: int = 0


@dataclasses.dataclass(frozen=True, slots=True)
class NoiseBurst(HealthEvent):
    """Consecutive samples differ by more than the channel's plausible step."""

    step: float = 0.0


@dataclasses.dataclass(frozen=True, slots=True)
class TransportDown(HealthEvent):
    """The transport (bus or serial port) failed; the driver keeps trying to reconnect."""

    detail: str = ""


@dataclasses.dataclass(frozen=True, slots=True)
class Recovered(HealthEvent):
    """A channel that was stale, faulty or disconnected delivers valid data again."""

    previous: str = ""


@dataclasses.dataclass(slots=True)
class ReadingBlock:
    """Many valid readings of one channel at once (status ok), and per reading its value, raw
    value and source time. Received together, they have one clock and wall time (`t_clock`,
    `t_host`); received at several times and handed over at once (a replay's run of batches,
    `drivers.replay_transport`), each has its own (`clocks`, `hosts`) and `t_clock`, `t_host`
    are the last one's. `readings()` gives them as `Reading`s, in order."""

    driver: str
    channel: str
    values: np.ndarray  # float64
    raws: np.ndarray  # int64
    t_clock: float
    t_host: float
    t_source: np.ndarray  # float64
    unit: str = ""
    bounds: tuple[float, float] | None = None  # no later than the earliest t_source, no earlier
    # than the latest (None: not known)
    clocks: np.ndarray | None = None  # each reading's clock time (None: all t_clock)
    hosts: np.ndarray | None = None  # each reading's wall time (None: all t_host)

    def __len__(self) -> int:
        return len(self.values)

    def last(self) -> Reading:
        """The last reading of the block."""
        return Reading(
            self.driver,
            self.channel,
            float(self.values[-1]),
            int(self.raws[-1]),
            self.t_clock,
            self.t_host,
            True,
            "ok",
            float(self.t_source[-1]),
            self.unit,
        )

    def readings(self) -> list[Reading]:
        n = len(self.values)
        clocks = [self.t_clock] * n if self.clocks is None else self.clocks.tolist()
        hosts = [self.t_host] * n if self.hosts is None else self.hosts.tolist()
        return [
            Reading(self.driver, self.channel, v, r, c, h, True, "ok", t, self.unit)
            for v, r, t, c, h in zip(
                self.values.tolist(),
                self.raws.tolist(),
                self.t_source.tolist(),
                clocks,
                hosts,
                strict=True,
            )
        ]
