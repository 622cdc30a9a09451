"""Faults on demand: what can go wrong on a rig, scheduled from configuration or injected while
the simulation runs.

| kind | target | effect |
|---|---|---|
| drop | a board | each frame of the board is lost with `probability` |
| stuck | a board (and channel) | the channel repeats its last raw value |
| noise | a board (and channel) | `magnitude` (SI units) of extra noise on the channel |
| garble | meter | a line is replaced by garbage with `probability` |
| partial | meter | a line is cut short with `probability` |
| disconnect | a board or meter | the board falls silent, or the meter's pty goes; then back |
| silence | bus | no CAN frame at all |
| servo | servo (and channel) | the axis faults and stops; the fault latches until cleared |
| duplicate | a board | a frame is sent twice (same sequence number) with `probability` |
| offset | a board (and channel), meter | `magnitude` (SI units) added to the true value |

Targets: encoder, rotary, adc, servo, meter, bus; `TARGETS_OF` says which targets a kind can act
on and `CHANNELS` how many channels a target has. A fault is active from `start` for `duration`
seconds of rig time. An offset drives a sensor beyond its range (an inclinometer past the ADC's
input range, the LVDT past its stroke).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal, get_args

FaultKind = Literal[
    "drop",
    "stuck",
    "noise",
    "garble",
    "partial",
    "disconnect",
    "silence",
    "servo",
    "duplicate",
    "offset",
]
TARGETS = ("encoder", "rotary", "adc", "servo", "meter", "bus")
BOARDS = ("encoder", "rotary", "adc", "servo")
TARGETS_OF: dict[str, tuple[str, ...]] = {
    "drop": BOARDS,
    "stuck": ("encoder", "rotary", "adc"),
    "noise": ("encoder", "rotary", "adc", "meter"),
    "garble": ("meter",),
    "partial": ("meter",),
    "disconnect": (*BOARDS, "meter"),
    "silence": ("bus",),
    "servo": ("servo",),
    "duplicate": BOARDS,
    "offset": ("encoder", "rotary", "adc", "meter"),
}
CHANNELS = {"encoder": 6, "rotary": 1, "adc": 3, "servo": 6, "meter": 1, "bus": 0}
KINDS: tuple[str, ...] = get_args(FaultKind)


@dataclasses.dataclass(frozen=True)
class Fault:
    kind: FaultKind
    target: str
    channel: int | None = None
    start: float = 0.0
    duration: float = math.inf
    probability: float = 1.0
    magnitude: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown fault kind {self.kind!r} (one of {', '.join(KINDS)})")
        if self.target not in TARGETS:
            raise ValueError(f"unknown fault target {self.target!r} (one of {', '.join(TARGETS)})")
        if self.target not in TARGETS_OF[self.kind]:
            can = ", ".join(TARGETS_OF[self.kind])
            raise ValueError(f"a {self.kind} fault cannot act on {self.target!r} (only on {can})")
        if self.channel is not None and not 0 <= self.channel < CHANNELS[self.target]:
            n = CHANNELS[self.target]
            raise ValueError(
                f"channel {self.channel} of {self.target!r}: it has channels 0..{n - 1}"
                if n
                else f"{self.target!r} has no channels"
            )
        if not 0.0 <= self.probability <= 1.0:
            raise ValueError(f"fault probability must lie in [0, 1], got {self.probability}")
        if not (math.isfinite(self.start) and self.start >= 0):
            raise ValueError(f"fault start must be a finite time >= 0, got {self.start}")
        if not self.duration > 0:
            raise ValueError(f"fault duration must be > 0 (inf: for ever), got {self.duration}")
        if not math.isfinite(self.magnitude):
            raise ValueError(f"fault magnitude must be finite, got {self.magnitude}")

    def active(self, t: float) -> bool:
        return self.start <= t < self.start + self.duration

    def hits(self, channel: int | None) -> bool:
        return self.channel is None or channel is None or self.channel == channel


class FaultSet:
    """The faults of a running rig; `inject` and `clear` work while it runs."""

    def __init__(self, faults: list[Fault] | None = None) -> None:
        self.faults: list[Fault] = list(faults or [])

    def inject(self, fault: Fault) -> None:
        self.faults.append(fault)

    def clear(self, kind: str | None = None, target: str | None = None) -> None:
        self.faults = [
            f
            for f in self.faults
            if not ((kind is None or f.kind == kind) and (target is None or f.target == target))
        ]

    def find(self, kind: str, target: str, t: float, channel: int | None = None) -> Fault | None:
        for f in self.faults:
            if f.kind == kind and f.target == target and f.active(t) and f.hits(channel):
                return f
        return None
