"""The one interface every transport offers its drivers, whatever is behind it: a CAN bus, a
serial line, or a recorded stream played back (`drivers.replay_transport`).

A driver only needs these methods, so a simulator, real hardware and a replay are interchangeable
behind them (the choice is made by the rig file, or by `daq replay`):

- `subscribe(ids, handler)`: deliver received traffic to `handler`, any number of subscribers. A
  CAN transport delivers frames with the given arbitration ids (None: all) to `on_frame`; a serial
  transport has no ids (None) and delivers byte chunks to `on_bytes`, to every subscriber.
- `send(payload)`: a `can.Message` on a CAN transport, `bytes` on a serial one.
- `taps`: listeners of the raw traffic both ways (`drivers.tap`), for a recorder.
- `open()`, `close()`, and `health()`: a dict of counters and state (see `TransportHealth`).

`Subscribers` is the fan-out every implementation shares: by arbitration id, to all, and to the
handlers that take evidence of silence (`DriverBase.evidence`). Not modelled here: flow control
or priorities between subscribers (each is called in the order it subscribed).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any, Literal, Protocol, TypedDict, runtime_checkable

from drivers.tap import Taps

Kind = Literal["can", "serial"]


class TransportHealth(TypedDict):
    """What `Transport.health()` returns."""

    kind: Kind
    endpoint: str
    connected: bool
    rx: int  # frames (CAN) or bytes (serial) received
    tx: int  # frames or bytes sent
    last_rx: float | None  # clock time of the last receipt
    error: str | None  # the last failure, None if none


@runtime_checkable
class Transport(Protocol):
    """What a driver needs of a transport (see the module's docstring)."""

    name: str
    kind: Kind
    taps: Taps
    last_rx: float | None

    def subscribe(self, ids: Iterable[int] | None, handler: Any) -> None: ...

    def send(self, payload: Any) -> None: ...

    async def open(self) -> None: ...

    async def close(self) -> None: ...

    def health(self) -> TransportHealth: ...


class Subscribers:
    """The handlers of one transport: by arbitration id, for every message, and the watchers
    (handlers with `evidence` and `next_deadline`, told the source time of every frame)."""

    def __init__(self) -> None:
        self.by_id: dict[int, list[Any]] = {}
        self.all: list[Any] = []
        self.watchers: list[Any] = []
        self.version = 0  # counts the changes (a transport that lays out its handlers redoes it)

    def add(self, ids: Iterable[int] | None, handler: Any) -> None:
        self.version += 1
        if callable(getattr(handler, "evidence", None)) and handler not in self.watchers:
            self.watchers.append(handler)
        if ids is None:
            if handler not in self.all:
                self.all.append(handler)
            return
        for i in ids:
            listed = self.by_id.setdefault(int(i), [])
            if handler not in listed:
                listed.append(handler)

    def of(self, can_id: int) -> Iterator[Any]:
        """The handlers of a frame with this id: those of the id, then those of every frame."""
        yield from self.by_id.get(can_id, ())
        yield from self.all

    def unique(self) -> list[Any]:
        """Every handler once, in the order it subscribed."""
        seen: dict[int, Any] = {}
        for hs in [*self.by_id.values(), self.all]:
            for h in hs:
                seen.setdefault(id(h), h)
        return list(seen.values())

    def evidence(self, t_source: float, t_clock: float, t_host: float) -> None:
        """A frame taken at `t_source` arrived: its time is evidence of silence elsewhere."""
        for h in self.watchers:
            if t_source > h.next_deadline:
                h.next_deadline = h.evidence(t_source, t_clock, t_host)
