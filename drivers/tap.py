"""Taps: every transport hands its raw traffic (CAN frames, serial bytes) with host timestamps to
listeners, so that a recorder can log it and a replay back-end can feed it back later.

A listener that raises is removed and the failure is logged at ERROR: it never stops a transport
silently, and never silently keeps failing.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from typing import Literal

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True, slots=True)
class RawRecord:
    """One unit of raw traffic: a CAN frame (can_id and data) or a chunk of serial bytes."""

    transport: str
    kind: Literal["can", "serial"]
    direction: Literal["rx", "tx"]
    t_host: float
    t_clock: float
    data: bytes
    can_id: int = -1
    stamp: float = 0.0  # a frame's own timestamp (wall seconds at its source; 0: none)
    extended: bool = False  # a frame with a 29-bit id


TapListener = Callable[[RawRecord], None]


class Taps:
    """The listeners of one transport."""

    def __init__(self, transport: str) -> None:
        self.transport = transport
        self._listeners: list[TapListener] = []

    def add(self, listener: TapListener) -> None:
        self._listeners.append(listener)

    def remove(self, listener: TapListener) -> None:
        if listener in self._listeners:
            self._listeners.remove(listener)

    def __bool__(self) -> bool:
        return bool(self._listeners)

    def emit(self, record: RawRecord) -> None:
        for listener in list(self._listeners):
            try:
                listener(record)
            except Exception:
                log.exception(
                    "tap listener %r of %s failed and was removed", listener, self.transport
                )
                self._listeners.remove(listener)
