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

Targets: encoder, rotary, adc, servo, meter, bus. A fault is active from `start` for `duration`
clock seconds.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

FaultKind = Literal["drop", "stuck", "noise", "garble", "partial", "disconnect", "silence", "servo"]
TARGETS = ("encoder", "rotary", "adc", "servo", "meter", "bus")
KINDS: tuple[str, ...] = (
    "drop",
    "stuck",
    "noise",
    "garble",
    "partial",
    "disconnect",
    "silence",
    "servo",
)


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
        if not 0.0 <= self.probability <= 1.0:
            raise ValueError(f"fault probability must lie in [0, 1], got {self.probability}")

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
