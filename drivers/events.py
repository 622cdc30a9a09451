"""Readings and health events: what every driver hands out.

A `Reading` is one converted value with its raw value and both timestamps; `valid` is False for
anything stale, faulty or unparsable, and such a value is never marked valid. Health events are
small typed records; each names the driver and the channel.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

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


@dataclasses.dataclass(frozen=True, slots=True)
class HealthEvent:
    """Base of health events: which driver and channel, when (clock and wall time)."""

    driver: str
    channel: str
    t_clock: float
    t_host: float

    @property
    def kind(self) -> str:
        return type(self).__name__


@dataclasses.dataclass(frozen=True, slots=True)
class Stale(HealthEvent):
    """No data for `periods` sample periods."""

    periods: float = 0.0


@dataclasses.dataclass(frozen=True, slots=True)
class SequenceGap(HealthEvent):
    """Frames were lost: the sequence counter jumped by more than one."""

    missed: int = 0


@dataclasses.dataclass(frozen=True, slots=True)
class ParseError(HealthEvent):
    """A frame or line that could not be converted."""

    text: str = ""


@dataclasses.dataclass(frozen=True, slots=True)
class DeviceFault(HealthEvent):
    """The device itself reports a fault (fault bit, over-range, servo fault)."""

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
