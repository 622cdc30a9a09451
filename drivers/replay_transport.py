"""Transports that play a recorded stream back: the frames and bytes a run received, each at the
clock time it was received then, to the same drivers (`drivers.transport` Transports).

`ReplayCan` hands recorded frames (with their own stamps, so their source times are the
original's) to its subscribers; `ReplaySerial` hands recorded chunks of bytes. Both keep what the
drivers send (`sent`: clock time and payload) instead of sending it, for a comparison with what
was sent then, and both tell their taps about traffic in both directions, as a live transport.

Timing. On a stepped loop (`drivers.stepped`) a record of clock time T is delivered at T
exactly, after everything else due at T has run - as the loop delivers a live in-process bus's
frames, by polling it before time moves on. On any other loop it is delivered when the clock
reaches T (late by the host's scheduling: `lateness` keeps how late each delivery was, in clock
seconds), from when `begin` is set (the replay sets it, and the clock, when its runtime starts,
so that setting up does not make the first records late). The drivers get the recorded clock
and wall times either way.

Silence: a gap between the records of a run on the stepped clock is a silence its transports
heard (they were polled at every instant), and the replay hears it too; in a run recorded in
real time a gap may be that host's own stall, which its drivers did not count against a device,
so it is not heard as silence (`heard_gaps` False): only the frames' source times then show a
silent channel.

Not modelled: the devices' answers to what is sent (a recorded stream cannot react), a bus error
or a lost connection during the original run beyond what its frames show, and the original's
batching of frames into reader calls (every record of one clock time is one batch).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
from collections.abc import Iterable
from typing import Any

import can
import numpy as np

from drivers.can_transport import MAX_STAMP_AGE, deliver, frame_record
from drivers.clock import Clock, wall_map
from drivers.frame_layout import payload_words
from drivers.stepped import FixedWallMap, SteppedLoop, stepped_loop
from drivers.stream import ChannelStream, evidence, resumes, take
from drivers.tap import FrameBlock, RawRecord, Taps
from drivers.transport import Subscribers, TransportHealth

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class Recorded:
    """One transport's received traffic, in the order it was received: clock and wall times,
    and for each record either a frame (`ids`, `stamps`, `extended`, `data`) or a chunk of bytes
    (`data` only, ids empty)."""

    t_clock: np.ndarray
    t_host: np.ndarray
    data: list[bytes]
    ids: np.ndarray | None = None
    stamps: np.ndarray | None = None
    extended: np.ndarray | None = None
    payload: np.ndarray | None = None  # frames: (n, 8) bytes, zero past each frame's length

    def __len__(self) -> int:
        return len(self.data)

    def frame_payload(self) -> np.ndarray:
        """The frames' payloads as an (n, 8) uint8 array (zero past each frame's length)."""
        if self.payload is not None:
            return self.payload
        out = np.zeros((len(self.data), 8), dtype=np.uint8)
        for k, d in enumerate(self.data):
            out[k, : len(d[:8])] = np.frombuffer(d[:8], dtype=np.uint8)
        return out


class _Player:
    """What both replay transports share: the records, their delivery on time, what was sent."""

    kind = "can"

    def __init__(self, name: str, recorded: Recorded, clock: Clock) -> None:
        self.name = name
        self.recorded = recorded
        self.clock = clock
        self.taps = Taps(name)
        self.subscribers = Subscribers()
        self.sent: list[tuple[float, Any]] = []
        self.delivered = 0  # records handed to the subscribers so far
        self.last_rx: float | None = None
        self.heard: float | None = None
        self.lateness: list[float] = []
        self.done = asyncio.Event()  # every record delivered
        # on a loop that is not stepped: delivery begins once this is set (None: at open)
        self.begin: asyncio.Event | None = None
        # whether a gap between records is a silence the original heard (a run on the stepped
        # clock: its transports were polled at every instant); in real time a gap may be the
        # original host's own stall, which its drivers did not count against a device
        self.heard_gaps = True
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stepped: SteppedLoop | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._task: asyncio.Task[None] | None = None
        self.error: str | None = None

    @property
    def what(self) -> str:
        return f"replay of {self.kind} transport {self.name!r}"

    def subscribe(self, ids: Iterable[int] | None, handler: Any) -> None:
        self.subscribers.add(ids, handler)

    def health(self) -> TransportHealth:
        return {
            "kind": self.kind,  # type: ignore[typeddict-item]
            "endpoint": f"{len(self.recorded)} recorded records",
            "connected": not self.done.is_set(),
            "rx": self.delivered,
            "tx": len(self.sent),
            "last_rx": self.last_rx,
            "error": self.error,
        }

    async def open(self) -> None:
        """Start delivering the records (from the first whose time has not passed)."""
        self._loop = asyncio.get_running_loop()
        self._stepped = stepped_loop(self._loop)
        if not len(self.recorded):
            self.done.set()
            return
        if self._stepped is not None:
            self._stepped.add_poller(self._poll)
            self._arm()
        else:
            self._task = self._loop.create_task(self._feed(), name=f"replay:{self.name}")

    async def close(self) -> None:
        if self._stepped is not None:
            self._stepped.remove_poller(self._poll)
            self._stepped = None
        if self._timer is not None:
            self._timer.cancel()
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    # -- on a stepped loop: a timer at the next record's time, delivery by the poller ----------
    def _next_time(self) -> float:
        return float(self.recorded.t_clock[self.delivered])

    def _arm(self) -> None:
        """A wake-up at the next record's time, so that the loop's time stops there."""
        assert self._stepped is not None and self._loop is not None
        at = self.clock.loop_time(self._next_time())  # type: ignore[attr-defined]
        self._timer = self._loop.call_at(max(at, self._loop.time()), _nothing)

    def _poll(self) -> int:
        """Before the loop's time moves on: the records due now go to the loop; with none due,
        the stream was heard to be quiet until now (as a live bus's poll says). A record due
        within the loop's clock resolution is due (as a timer that close would run), and is
        delivered with the loop's time at its own exactly."""
        loop = self._stepped
        assert loop is not None
        if self.delivered < len(self.recorded):
            at = self.clock.loop_time(self._next_time())  # type: ignore[attr-defined]
            if loop.time() + loop._clock_resolution >= at:
                loop.advance_to(at)
                stop = self._batch_end(self.delivered)
                loop.call_soon(self._deliver, self.delivered, stop)
                self.delivered = stop  # handed over: the next poll does not take them again
                return stop
        if self.heard_gaps and self.delivered < len(self.recorded):  # (past its end: nothing)
            now = self.clock.now()
            self.heard = now if self.heard is None else max(self.heard, now)
        return 0

    def _batch_end(self, start: int) -> int:
        """The end of the batch that starts at `start`: every record of the same clock time."""
        t = self.recorded.t_clock
        stop = start + 1
        while stop < len(t) and t[stop] == t[start]:
            stop += 1
        return stop

    def _deliver(self, start: int, stop: int) -> None:
        t_clock = float(self.recorded.t_clock[start])
        t_host = float(self.recorded.t_host[start])
        self.lateness.append(self.clock.now() - t_clock)
        self.last_rx = t_clock
        self._hand(start, stop, t_clock, t_host)
        self.heard = t_clock
        if stop >= len(self.recorded):
            self.done.set()
        elif self._stepped is not None:
            self._arm()

    # -- on any other loop: a task that sleeps until each record's time --------------------------
    async def _feed(self) -> None:
        if self.begin is not None:
            await self.begin.wait()
        start = 0
        while start < len(self.recorded):
            wait = float(self.recorded.t_clock[start]) - self.clock.now()
            if wait > 0:
                await self.clock.sleep(wait)
            if self.heard_gaps:  # nothing was due before this record: quiet until it
                self.heard = float(self.recorded.t_clock[start])
            stop = self._batch_end(start)
            self.delivered = stop
            self._deliver(start, stop)
            start = stop

    def _hand(self, start: int, stop: int, t_clock: float, t_host: float) -> None:
        raise NotImplementedError


def _nothing() -> None:
    """A timer's callback that only makes the loop's time stop at its instant."""


class ReplayCan(_Player):
    """A recorded CAN transport played back (see the module's docstring).

    Its records go to the drivers a batch (the records of one clock time) at a time through
    `StreamBatches` (`drivers.stream`) when every driver's state allows it, else frame by frame
    through `on_frame`: the same readings, counters and health events either way; `batched`
    counts the frames that went the batch way."""

    kind = "can"

    def __init__(self, name: str, recorded: Recorded, clock: Clock) -> None:
        super().__init__(name, recorded, clock)
        self._batches: StreamBatches | None = None
        self.batched = 0

    def _hand(self, start: int, stop: int, t_clock: float, t_host: float) -> None:
        r = self.recorded
        assert r.ids is not None and r.stamps is not None and r.extended is not None
        if self._batches is None or self._batches.version != self.subscribers.version:
            self._batches = StreamBatches.of(self.name, r, self.subscribers, self.clock)
        if self._batches.deliver(self.taps, start, stop, t_clock, t_host):
            self.batched += stop - start
            return
        batch = [
            can.Message(
                timestamp=float(r.stamps[k]),
                arbitration_id=int(r.ids[k]),
                is_extended_id=bool(r.extended[k]),
                data=r.data[k],
            )
            for k in range(start, stop)
        ]
        deliver(self.subscribers, self.taps, self.name, self.clock, batch, t_clock, t_host)

    def send(self, msg: can.Message) -> None:
        """Keep the frame (it reaches no device) and tell the taps, as a live bus would."""
        t_clock = self.clock.now()
        self.sent.append((t_clock, msg))
        if self.taps:
            stamp = msg.timestamp
            self.taps.emit(frame_record(self.name, "tx", msg, stamp or 0.0, t_clock))


class ReplaySerial(_Player):
    """A recorded serial line played back (see the module's docstring)."""

    kind = "serial"

    def subscribe(self, ids: Iterable[int] | None, handler: Any) -> None:
        if ids is not None:
            raise ValueError(f"{self.what}: a serial line has no message ids")
        self.subscribers.add(None, handler)

    def _hand(self, start: int, stop: int, t_clock: float, t_host: float) -> None:
        data = b"".join(self.recorded.data[start:stop])
        if self.taps:
            self.taps.emit(RawRecord(self.name, "serial", "rx", t_host, t_clock, data))
        for h in self.subscribers.all:
            h.on_bytes(data, t_clock, t_host)

    def send(self, data: bytes) -> None:
        t_clock = self.clock.now()
        self.sent.append((t_clock, bytes(data)))
        if self.taps:
            self.taps.emit(RawRecord(self.name, "serial", "tx", 0.0, t_clock, bytes(data)))


@dataclasses.dataclass
class StreamBatches:
    """A recorded CAN stream laid out for the batch path: each subscriber's channels checked
    ahead (`DriverBase.frame_streams`), where each batch (the records of one clock time) begins
    in each channel's samples, and the source time of every record. `active` is False when some
    subscriber takes frames one by one only, or the clock's stamps are not a fixed map."""

    name: str
    recorded: Recorded
    version: int
    active: bool
    # each subscriber, its channels (with where each batch begins in their samples, and each
    # sample's source time), whether it watches for silence
    drivers: list[tuple[Any, list[tuple[ChannelStream, list[int], np.ndarray]], bool]]
    at: dict[int, int]  # the first record of a batch (or the end) -> its number
    source: np.ndarray  # each record's source time (its stamp on the clock)
    lo: list[float]  # per batch: the earliest and the latest source time
    hi: list[float]
    stamped: list[bool]  # per batch: every record carries a stamp
    clock: Clock
    payload: np.ndarray
    dlc: np.ndarray

    @staticmethod
    def of(name: str, r: Recorded, subs: Subscribers, clock: Clock) -> StreamBatches:
        assert r.ids is not None and r.stamps is not None
        ids = np.asarray(r.ids, dtype=np.int64)
        payload = r.frame_payload()
        dlc = np.array([len(d) for d in r.data], dtype=np.int64)
        t = np.asarray(r.t_clock)
        starts = np.flatnonzero(np.diff(t) != 0) + 1 if len(t) else np.zeros(0, dtype=np.int64)
        bounds = np.concatenate(([0], starts, [len(t)])).astype(np.int64)
        wm = wall_map(clock)
        handlers = subs.unique()
        # a fixed map: every frame's stamp gives the same source time whenever it is asked
        active = isinstance(wm, FixedWallMap) and all(h in handlers for h in subs.watchers)
        drivers: list[tuple[Any, list[tuple[ChannelStream, list[int], np.ndarray]], bool]] = []
        stamps = np.asarray(r.stamps, dtype=np.float64)
        source = np.asarray(wm.clock_of(stamps), dtype=np.float64)
        if active and len(t):
            words = payload_words(payload)
            for h in handlers:
                make = getattr(h, "frame_streams", None)
                streams = make(ids, words, dlc) if callable(make) else None
                if streams is None:
                    active = False
                    break
                cuts = [
                    (s, np.searchsorted(s.positions, bounds).tolist(), source[s.positions])
                    for s in streams
                ]
                drivers.append((h, cuts, h in subs.watchers))
        if len(t):
            lo = np.minimum.reduceat(source, bounds[:-1]).tolist()
            hi = np.maximum.reduceat(source, bounds[:-1]).tolist()
            stamped = np.logical_and.reduceat(stamps != 0, bounds[:-1]).tolist()
        else:
            lo, hi, stamped = [], [], []
        return StreamBatches(
            name,
            r,
            subs.version,
            active,
            drivers,
            {int(b): k for k, b in enumerate(bounds.tolist())},
            source,
            lo,
            hi,
            stamped,
            clock,
            payload,
            dlc.astype(np.uint8),
        )

    def deliver(self, taps: Taps, start: int, stop: int, t_clock: float, t_host: float) -> bool:
        """Records [start, stop) (one batch) to every subscriber at once, when each can take
        them so (`drivers.stream`); False, with nothing done, when one cannot."""
        if not self.active:
            return False
        i0, i1 = self.at.get(start), self.at.get(stop)
        if i0 is None or i1 is None or i1 != i0 + 1 or not self.stamped[i0]:
            return False
        # every stamp believable (`can_transport.source_time`): the same times for all
        age_lo = self.clock.now() - self.hi[i0]
        age_hi = self.clock.now() - self.lo[i0]
        if not (age_lo > -1.0 and age_hi < MAX_STAMP_AGE):
            return False
        ev = self.source[start:stop]
        latest = self.hi[i0]
        plans = []
        for d, cuts, watcher in self.drivers:
            spans = {}
            sources = []
            for s, cut, src in cuts:
                a, b = cut[i0], cut[i1]
                if a == b:
                    continue
                if not (resumes(d, s, a, b) and d.stream_resumes(s, a)):
                    return False
                spans[s.channel] = (s, a, b)
                sources.append(src[a:b])
            after = None
            if watcher and latest > d.next_deadline:  # (else no frame is evidence to it)
                after = evidence(d, spans, ev, start)
                if after is None:
                    return False
            plans.append((d, spans, sources, after))
        r = self.recorded
        assert r.ids is not None and r.stamps is not None and r.extended is not None
        if taps:
            taps.emit_block(
                FrameBlock(
                    self.name,
                    t_host,
                    t_clock,
                    r.stamps[start:stop],
                    r.ids[start:stop],
                    r.extended[start:stop],
                    self.dlc[start:stop],
                    self.payload[start:stop],
                )
            )
        bounds = (self.lo[i0], latest)
        for d, spans, sources, after in plans:
            for (s, a, b), t_src in zip(spans.values(), sources, strict=True):
                take(d, s, a, b, t_src, t_clock, t_host, bounds)
                d.stream_taken(s, b - 1)
            if after is not None:
                d._first_evidence, d.next_deadline = after
        return True
