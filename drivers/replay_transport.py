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

Runs. On a stepped loop, the batches due before anything else could run there (the loop's
next timer, another player's next record: `_horizon`) are handed over at once, as one run,
when nothing is waiting to run at the present instant and no task awaits a reading: nothing
could look at the drivers between those batches, so they are taken as they would be one at a
time (the same samples, states, readings with their own times, raw records), and the loop's
time is then the last one's. A run the batch path cannot take whole goes batch by batch. On
any other loop there are no runs.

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
import math
from collections.abc import Iterable
from typing import Any

import can
import numpy as np

from drivers.can_transport import MAX_STAMP_AGE, deliver, frame_record
from drivers.clock import Clock, wall_map
from drivers.frame_layout import payload_words
from drivers.stepped import FixedWallMap, SteppedClock, SteppedLoop, stepped_loop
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
        t = np.asarray(recorded.t_clock)
        self._in_order = bool(np.all(t[1:] >= t[:-1]))  # (records of one time are then together)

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
                stop = self._run_end(self.delivered, self._batch_end(self.delivered), loop)
                loop.call_soon(self._deliver, self.delivered, stop)
                self.delivered = stop  # handed over: the next poll does not take them again
                return stop
        self._quiet_until_now()
        return 0

    def _quiet_until_now(self) -> None:
        """Nothing was due before now: the stream was heard to be quiet until now (past its end:
        nothing is heard)."""
        if self.heard_gaps and self.delivered < len(self.recorded):
            now = self.clock.now()
            self.heard = now if self.heard is None else max(self.heard, now)

    def _run_end(self, start: int, stop: int, loop: SteppedLoop) -> int:
        """Where the records handed over at once from `start` end: the batch's end `stop` (a
        player that delivers a run of batches at once extends it: `ReplayCan`)."""
        return stop

    def _horizon(self, loop: SteppedLoop) -> float:
        """The loop's time of the first thing, other than this player's records, that could
        happen: a timer, another player's next record (-inf with a poller that is not a
        player's, while the loop follows real time, or while it waits for an answer on a
        descriptor)."""
        if loop.holds or loop.io_expected:
            return -math.inf
        h = math.inf
        for handle in loop._scheduled:
            if handle is not self._timer and not handle.cancelled():
                h = min(h, handle.when())
        for poll in loop.pollers:
            other = getattr(poll, "__self__", None)
            if other is self:
                continue
            if not isinstance(other, _Player):
                return -math.inf
            if other.delivered < len(other.recorded):
                h = min(h, other.clock.loop_time(other._next_time()))  # type: ignore[attr-defined]
        return h

    def _batch_end(self, start: int) -> int:
        """The end of the batch that starts at `start`: every record of the same clock time
        (those that follow it, found by a search when the records are in the order of their
        times)."""
        t = self.recorded.t_clock
        if self._in_order:
            return int(t.searchsorted(t[start], side="right"))
        stop = start + 1
        while stop < len(t) and t[stop] == t[start]:
            stop += 1
        return stop

    def _deliver(self, start: int, stop: int) -> None:
        t_clock = float(self.recorded.t_clock[start])
        t_host = float(self.recorded.t_host[start])
        self.lateness.append(self.clock.now() - t_clock)
        self.last_rx = t_clock
        end = self._hand(start, stop, t_clock, t_host)
        if end < stop:  # a run refused: its first batch went, the rest wait for their times
            self.delivered = end
        last = float(self.recorded.t_clock[end - 1])
        if last != t_clock and self._stepped is not None:
            # a run of batches: each was delivered as at its own time, the loop's time is now
            # the last one's (nothing else was due before it: `ReplayCan._run_end`), and the
            # other players were polled until then, as between batches, and heard nothing
            later = self.recorded.t_clock[self._batch_starts(start, end)[1:]]
            self.lateness.extend((self.clock.reading_at(later) - later).tolist())  # type: ignore[attr-defined]
            self._stepped.advance_to(self.clock.loop_time(last))  # type: ignore[attr-defined]
            self.last_rx = last
            for poll in self._stepped.pollers:
                other = getattr(poll, "__self__", None)
                if isinstance(other, _Player) and other is not self:
                    other._quiet_until_now()
        self.heard = self.last_rx
        if end >= len(self.recorded):
            self.done.set()
        elif self._stepped is not None:
            self._arm()

    def _batch_starts(self, start: int, stop: int) -> np.ndarray:
        """The first record of every batch in [start, stop)."""
        t = self.recorded.t_clock[start:stop]
        return start + np.concatenate(([0], np.flatnonzero(t[1:] != t[:-1]) + 1))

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

    def _hand(self, start: int, stop: int, t_clock: float, t_host: float) -> int:
        """Records [start, stop) to the subscribers and the taps; returns where it got to
        (`stop`, or the end of the first batch of a run it could not take whole)."""
        raise NotImplementedError


def _nothing() -> None:
    """A timer's callback that only makes the loop's time stop at its instant."""


class ReplayCan(_Player):
    """A recorded CAN transport played back (see the module's docstring).

    Its records go to the drivers a batch (the records of one clock time) at a time through
    `StreamBatches` (`drivers.stream`) when every driver's state allows it, else frame by frame
    through `on_frame`: the same readings, counters and health events either way; `batched`
    counts the frames that went the batch way. On a stepped loop the batches due before anything
    else could run go as one run (`_run_end`; `runs` counts them), which the loop then does not
    turn for one by one."""

    kind = "can"

    def __init__(self, name: str, recorded: Recorded, clock: Clock) -> None:
        super().__init__(name, recorded, clock)
        self._batches: StreamBatches | None = None
        self.batched = 0
        self.runs = 0  # runs of several batches taken whole at once (`_run_end`)
        self._no_runs_before = 0  # after a run refused: batch by batch up to where it would end

    def _layout(self) -> StreamBatches:
        if self._batches is None or self._batches.version != self.subscribers.version:
            self._batches = StreamBatches.of(self.name, self.recorded, self.subscribers, self.clock)
        return self._batches

    def _run_end(self, start: int, stop: int, loop: SteppedLoop) -> int:
        """A run of batches handed over at once: every batch from `start` on due before
        anything else could happen on the loop (`_horizon`), when the batch path can take them
        (`StreamBatches.run_end`). The drivers then get the same samples, states and readings
        as batch by batch, and nothing that could look at them runs in between."""
        batches = self._layout()
        if start < self._no_runs_before:
            return stop
        if not self._in_order or not batches.active or batches.loop_times is None or loop._ready:  # type: ignore[attr-defined]
            return stop  # (something handed to the loop already runs at this instant)
        for d, _, _ in batches.drivers:
            waiting = getattr(d, "readers_waiting", None)
            if not callable(waiting) or waiting():
                return stop  # a task woken by a reading would run between the batches
        return batches.run_end(start, stop, loop.time(), self._horizon(loop))

    def _hand(self, start: int, stop: int, t_clock: float, t_host: float) -> int:
        r = self.recorded
        assert r.ids is not None and r.stamps is not None and r.extended is not None
        batches = self._layout()
        first = self._batch_end(start)
        if batches.deliver(self.taps, start, stop, t_clock, t_host):
            self.batched += stop - start
            self.runs += first < stop
            return stop
        if first < stop:  # a run not taken whole: its first batch alone, the rest one by one
            self._no_runs_before = stop
            stop = first
            if batches.deliver(self.taps, start, stop, t_clock, t_host):
                self.batched += stop - start
                return stop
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
        return stop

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

    def _hand(self, start: int, stop: int, t_clock: float, t_host: float) -> int:
        data = b"".join(self.recorded.data[start:stop])
        if self.taps:
            self.taps.emit(RawRecord(self.name, "serial", "rx", t_host, t_clock, data))
        for h in self.subscribers.all:
            h.on_bytes(data, t_clock, t_host)
        return stop

    def send(self, data: bytes) -> None:
        t_clock = self.clock.now()
        self.sent.append((t_clock, bytes(data)))
        if self.taps:
            self.taps.emit(RawRecord(self.name, "serial", "tx", 0.0, t_clock, bytes(data)))


# one channel of a subscriber in the stream: its samples, the first of each batch's among them
# (and the end), each one's source time, and its clock and wall time as delivered (as arrays and
# as lists)
_Cut = tuple[ChannelStream, list[int], np.ndarray, np.ndarray, np.ndarray, list[float], list[float]]


@dataclasses.dataclass
class StreamBatches:
    """A recorded CAN stream laid out for the batch path: each subscriber's channels checked
    ahead (`DriverBase.frame_streams`), where each batch (the records of one clock time) begins
    in each channel's samples, and the source time of every record. `active` is False when some
    subscriber takes frames one by one only, or the clock's stamps are not a fixed map.

    A run of consecutive batches can be taken at once (`deliver` of [start, stop) spanning
    several): each driver's channels then take all their samples of the run as one block, whose
    readings keep their own batch's clock and wall times. That is what the batches one by one
    would give, for a run that no one looks at in between and whose batches come at their own
    times (`ReplayCan._run_end`, `run_end`): the checks that decide the batch path (`resumes`,
    the stamps' ages at each batch's time, `evidence`) hold for the run as a whole exactly when
    they hold for each of its batches in turn, since a batch taken whole leaves the driver in
    the state the stream assumes for the next. The same readings of each channel, in the same
    order: a queue that mixes a driver's channels holds a run's readings channel by channel,
    where batch by batch they would alternate batch by batch."""

    name: str
    recorded: Recorded
    version: int
    active: bool
    # each subscriber, its channels (with where each batch begins in their samples, and each
    # sample's source time), whether it watches for silence
    drivers: list[tuple[Any, list[_Cut], bool]]
    at: dict[int, int]  # the first record of a batch (or the end) -> its number
    source: np.ndarray  # each record's source time (its stamp on the clock)
    lo: list[float]  # per batch: the earliest and the latest source time
    hi: list[float]
    stamped: list[bool]  # per batch: every record carries a stamp
    clock: Clock
    payload: np.ndarray
    dlc: np.ndarray
    bounds: np.ndarray  # the first record of each batch, then the end
    host: np.ndarray  # each record's wall time as delivered: its batch's first record's
    unstamped: np.ndarray  # per batch and one more: how many of the batches before lack a stamp
    lo_a: np.ndarray  # lo and hi as arrays
    hi_a: np.ndarray
    # on a stepped clock: each batch's loop time, and whether its stamps are believable when it
    # is delivered at that time (None on any other clock: no runs)
    loop_times: np.ndarray | None
    aged_ok: np.ndarray | None
    clean: np.ndarray  # per batch: every sample of every subscriber's channels in it is clean

    @staticmethod
    def of(name: str, r: Recorded, subs: Subscribers, clock: Clock) -> StreamBatches:
        assert r.ids is not None and r.stamps is not None
        ids = np.asarray(r.ids, dtype=np.int64)
        payload = r.frame_payload()
        dlc = np.array([len(d) for d in r.data], dtype=np.int64)
        t = np.asarray(r.t_clock, dtype=np.float64)
        starts = np.flatnonzero(np.diff(t) != 0) + 1 if len(t) else np.zeros(0, dtype=np.int64)
        bounds = np.concatenate(([0], starts, [len(t)])).astype(np.int64)
        wm = wall_map(clock)
        handlers = subs.unique()
        # a fixed map: every frame's stamp gives the same source time whenever it is asked
        active = isinstance(wm, FixedWallMap) and all(h in handlers for h in subs.watchers)
        stamps = np.asarray(r.stamps, dtype=np.float64)
        source = np.asarray(wm.clock_of(stamps), dtype=np.float64)
        first = bounds[:-1]
        if len(t):
            lo_a = np.minimum.reduceat(source, first)
            hi_a = np.maximum.reduceat(source, first)
            stamped_a = np.logical_and.reduceat(stamps != 0, first)
            host = np.repeat(np.asarray(r.t_host, dtype=np.float64)[first], np.diff(bounds))
        else:
            lo_a = hi_a = np.zeros(0)
            stamped_a = np.zeros(0, dtype=bool)
            host = np.zeros(0)
        unstamped = np.concatenate(([0], np.cumsum(~stamped_a))).astype(np.int64)
        drivers: list[tuple[Any, list[_Cut], bool]] = []
        clean = np.ones(len(first), dtype=bool)
        if active and len(t):
            words = payload_words(payload)
            for h in handlers:
                make = getattr(h, "frame_streams", None)
                streams = make(ids, words, dlc) if callable(make) else None
                if streams is None:
                    active = False
                    break
                cuts: list[_Cut] = []
                for st in streams:
                    p = st.positions
                    cut = p.searchsorted(bounds)
                    clean &= np.diff(st.dirty[cut]) == 0
                    clk, hst = t[p], host[p]  # each sample's times as delivered
                    cuts.append((st, cut.tolist(), source[p], clk, hst, clk.tolist(), hst.tolist()))
                drivers.append((h, cuts, h in subs.watchers))
        loop_times = aged_ok = None
        if isinstance(clock, SteppedClock) and len(t):
            loop_times = clock.loop_time(t[first])
            now = clock.reading_at(t[first])
            aged_ok = (now - hi_a > -1.0) & (now - lo_a < MAX_STAMP_AGE)
        return StreamBatches(
            name,
            r,
            subs.version,
            active,
            drivers,
            {int(b): k for k, b in enumerate(bounds.tolist())},
            source,
            lo_a.tolist(),
            hi_a.tolist(),
            stamped_a.tolist(),
            clock,
            payload,
            dlc.astype(np.uint8),
            bounds,
            host,
            unstamped,
            lo_a,
            hi_a,
            loop_times,
            aged_ok,
            clean,
        )

    def run_end(self, start: int, stop: int, now: float, horizon: float) -> int:
        """The end of the run of batches from `start` (whose first batch ends at `stop`,
        delivered at the loop's time `now`) that come after `now` and before the loop's time
        `horizon`, each more than the loop's resolution away from both (a timer, or a record,
        that close runs first, as does a batch already due at `now`); every one of them clean
        (`ChannelStream`), stamped and believable when delivered at its own time (the first is
        checked when it is delivered)."""
        i0 = self.at.get(start)
        if i0 is None or self.loop_times is None or self.aged_ok is None or not self.clean[i0]:
            return stop
        if not self.stamped[i0]:
            return stop
        after = now + 2 * math.ulp(now)
        if i0 + 1 >= len(self.loop_times) or self.loop_times[i0 + 1] <= after:
            return stop
        before = horizon - 2 * math.ulp(horizon) if math.isfinite(horizon) else horizon
        j = int(self.loop_times.searchsorted(before, side="left"))
        k = i0 + 1
        while k < j and self.stamped[k] and self.aged_ok[k] and self.clean[k]:
            k += 1
        return int(self.bounds[k]) if k > i0 + 1 else stop

    def deliver(self, taps: Taps, start: int, stop: int, t_clock: float, t_host: float) -> bool:
        """Records [start, stop) (one batch, or a run of them: see the class's docstring) to
        every subscriber at once, when each can take them so (`drivers.stream`); False, with
        nothing done, when one cannot."""
        if not self.active:
            return False
        i0, i1 = self.at.get(start), self.at.get(stop)
        if i0 is None or i1 is None or i1 <= i0 or self.unstamped[i1] != self.unstamped[i0]:
            return False
        run = i1 > i0 + 1
        if run and (self.aged_ok is None or not self.aged_ok[i0 + 1 : i1].all()):
            return False
        # every stamp believable (`can_transport.source_time`): the same times for all
        age_lo = self.clock.now() - self.hi[i0]
        age_hi = self.clock.now() - self.lo[i0]
        if not (age_lo > -1.0 and age_hi < MAX_STAMP_AGE):
            return False
        ev = self.source[start:stop]
        if run:
            earliest = float(self.lo_a[i0:i1].min())
            latest = float(self.hi_a[i0:i1].max())
        else:
            earliest, latest = self.lo[i0], self.hi[i0]
        plans = []
        for d, cuts, watcher in self.drivers:
            spans = {}
            sources = []
            for s, cut, src, clk, hst, clk_, hst_ in cuts:
                a, b = cut[i0], cut[i1]
                if a == b:
                    continue
                if not (resumes(d, s, a, b) and d.stream_resumes(s, a)):
                    return False
                spans[s.channel] = (s, a, b)
                sources.append((src[a:b], clk, hst, clk_, hst_))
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
                    clocks=r.t_clock[start:stop] if run else None,
                    hosts=self.host[start:stop] if run else None,
                )
            )
        bounds = (earliest, latest)
        for d, spans, sources, after in plans:
            for (s, a, b), (t_src, clk, hst, clk_, hst_) in zip(
                spans.values(), sources, strict=True
            ):
                if run:  # each reading with its own batch's times, the block with the last's
                    take(d, s, a, b, t_src, clk_[b - 1], hst_[b - 1], bounds, clk[a:b], hst[a:b])
                else:
                    take(d, s, a, b, t_src, t_clock, t_host, bounds)
                d.stream_taken(s, b - 1)
            if after is not None:
                d._first_evidence, d.next_deadline = after
        return True
