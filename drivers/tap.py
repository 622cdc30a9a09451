"""Taps: every transport hands its raw traffic (CAN frames, serial bytes) with host timestamps to
listeners, so that a recorder can log it and a replay back-end can feed it back later.

A transport that hands over many frames at once (a replay) may tap them as one `FrameBlock`:
a listener added with `blocks=True` gets the block, any other gets its records one by one.

A listener that raises is removed and the failure is logged at ERROR: it never stops a transport
silently, and never silently keeps failing.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from typing import Any, Literal

import numpy as np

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


@dataclasses.dataclass(slots=True)
class FrameBlock:
    """Received CAN frames of one transport as columns: per frame its stamp, id, extended flag,
    length and payload ((n, 8) bytes, zero past the length). Received together, they have one
    clock and one wall time (`t_clock`, `t_host`); received at several times and handed over at
    once (a replay's run of batches), each has its own (`clocks`, `hosts`), and `t_clock`,
    `t_host` are the first one's."""

    transport: str
    t_host: float
    t_clock: float
    stamps: np.ndarray
    ids: np.ndarray
    extended: np.ndarray
    dlc: np.ndarray
    payload: np.ndarray
    kind: Literal["can"] = "can"
    direction: Literal["rx"] = "rx"
    clocks: np.ndarray | None = None  # each frame's clock time (None: all t_clock)
    hosts: np.ndarray | None = None  # each frame's wall time (None: all t_host)

    def __len__(self) -> int:
        return len(self.ids)

    def clock_column(self) -> np.ndarray:
        """Each frame's clock time."""
        return np.full(len(self), self.t_clock) if self.clocks is None else self.clocks

    def host_column(self) -> np.ndarray:
        """Each frame's wall time."""
        return np.full(len(self), self.t_host) if self.hosts is None else self.hosts

    def records(self) -> list[RawRecord]:
        """The block as raw records, one a frame."""
        clocks, hosts = self.clock_column().tolist(), self.host_column().tolist()
        return [
            RawRecord(
                self.transport,
                "can",
                "rx",
                hosts[k],
                clocks[k],
                bytes(self.payload[k, : int(self.dlc[k])]),
                int(self.ids[k]),
                stamp=float(self.stamps[k]),
                extended=bool(self.extended[k]),
            )
            for k in range(len(self.ids))
        ]


TapListener = Callable[[Any], None]


class Taps:
    """The listeners of one transport."""

    def __init__(self, transport: str) -> None:
        self.transport = transport
        self._listeners: list[TapListener] = []
        self._blocks: list[TapListener] = []  # the listeners that take a FrameBlock whole

    def add(self, listener: TapListener, *, blocks: bool = False) -> None:
        """A listener of every record; `blocks`: it takes a `FrameBlock` whole too."""
        self._listeners.append(listener)
        if blocks:
            self._blocks.append(listener)

    def remove(self, listener: TapListener) -> None:
        if listener in self._listeners:
            self._listeners.remove(listener)
        if listener in self._blocks:
            self._blocks.remove(listener)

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
                self.remove(listener)

    def emit_block(self, block: FrameBlock) -> None:
        """A block of received frames: whole to the listeners that take blocks, record by record
        to the others."""
        records: list[RawRecord] | None = None
        for listener in list(self._listeners):
            try:
                if listener in self._blocks:
                    listener(block)
                else:
                    if records is None:
                        records = block.records()
                    for r in records:
                        listener(r)
            except Exception:
                log.exception(
                    "tap listener %r of %s failed and was removed", listener, self.transport
                )
                self.remove(listener)
