"""The driver protocol and the machinery its implementations share: subscribers, latest values,
per-channel health with staleness, sequence, duplicate, stuck-value and step checks.

A driver is anything that matches `Driver` (a runtime-checkable Protocol). `DriverBase` is the
common implementation: a subclass converts its frames or bytes and calls `_sample`, and the base
decides validity. A value is valid only when it is fresh, its frame carried no fault, it lies in
the sensor's range, its sequence counter did not jump, and it passed the stuck and step checks.

Staleness: a channel is stale once it has been silent for more than the limit (`stale_periods`
periods), counted from its last sample or, for a channel that never delivered, from the driver's
start (or the transport's return). Two ways to see it:

- proven in source time: the transport hands every driver (`evidence`) the source time of the
  frames it receives; a channel whose last sample (for one that never delivered: the first frame
  its transport brought since the driver started) is older than a frame of its transport by more
  than the limit is stale at once, with that frame's time as `Stale.t_source`. So the silence is
  measured on the devices' clock, whatever this host's delay, and a Stale comes with the first
  frame past the limit.
- the whole transport silent: a watchdog checks every `check_interval` clock seconds (a tenth of
  the limit, at least one period) and declares stale the channels of a transport that has
  received nothing for more than the limit - as far as the transport listened: a CAN
  transport's reader thread says until when it heard nothing (`heard`), so silence it did not
  hear because it was not scheduled does not count, nor does the time by which a check ran late.
  Such a Stale (`t_source` None) comes at the first check after the heard silence passed the
  limit; `Stale.late` says how late the host ran that check. If this process itself stalled (a
  check runs more than half the limit late), silence is counted afresh: frames waiting in a
  socket or queue while this process was not running are not a silent device, and a simulated
  device in this process was not running either. On a stepped clock over a replayed transport
  that hears only what it delivers, the checks that cannot find a silence are passed over
  (`_skip`): the same Stale events, at the same times.

A replay's batch path (`drivers.stream`) takes a batch of samples whole where `_sample` would
find nothing to report in any of them; `frame_streams`, `stream_resumes` and `stream_taken` are
what a driver adds for it.

Not detected: a device that keeps sending the same sequence number reads as duplicates, then as
stale.

Subscriber queues are bounded by their owner; what a full queue refuses is counted per channel
(`dropped_readings`, `dropped_events` in `health()`) and logged once per queue, never lost
silently.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import time
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from drivers.clock import Clock
from drivers.events import (
    DeviceFault,
    DuplicateFrame,
    HealthEvent,
    NoiseBurst,
    ParseError,
    Reading,
    ReadingBlock,
    Recovered,
    SequenceGap,
    Stale,
    Status,
    StuckValue,
    TransportDown,
)

if TYPE_CHECKING:
    from drivers.stream import ChannelStream

log = logging.getLogger(__name__)


@runtime_checkable
class Driver(Protocol):
    """What the runtime needs of a device driver."""

    name: str
    channels: tuple[str, ...]

    async def open(self) -> None: ...

    async def close(self) -> None: ...

    def subscribe(self, maxsize: int = 0) -> asyncio.Queue[Reading]: ...

    def events(self, maxsize: int = 0) -> asyncio.Queue[HealthEvent]: ...

    def latest(self, channel: str) -> Reading | None: ...

    def health(self) -> dict[str, dict[str, Any]]: ...


@dataclasses.dataclass
class ChannelHealth:
    """Counters and state of one channel."""

    status: Status = "starting"
    last_clock: float | None = None
    last_source: float | None = None
    first_source: float | None = None
    samples: int = 0
    valid_samples: int = 0
    gaps: int = 0
    missed: int = 0
    duplicates: int = 0
    parse_errors: int = 0
    partial_lines: int = 0
    faults: int = 0
    stale_events: int = 0
    dropped_readings: int = 0
    dropped_events: int = 0
    last_seq: int | None = None
    last_raw: Any = None
    same_raw: int = 0
    last_value: float | None = None
    last_good: float | None = None
    implausible: int = 0
    consistent: int = 0
    suspect: int = 0
    window_start: float | None = None
    window_samples: int = 0
    window_rate: float | None = None

    def count(self, t_clock: float, t_source: float) -> None:
        """Count a sample; the rate is measured in source time over windows of one second."""
        self.samples += 1
        if self.first_source is None:
            self.first_source = self.window_start = t_source
        self.last_clock, self.last_source = t_clock, t_source
        assert self.window_start is not None
        if t_source - self.window_start >= 1.0:
            self.window_rate = (self.samples - self.window_samples) / (t_source - self.window_start)
            self.window_start, self.window_samples = t_source, self.samples

    def rate(self) -> float:
        """Samples per second of source time over the last full window (since the first sample
        before there is one)."""
        if self.window_rate is not None:
            return self.window_rate
        if self.samples < 2 or self.last_source is None or self.first_source is None:
            return 0.0
        span = self.last_source - self.first_source
        return (self.samples - 1) / span if span > 0 else 0.0


def _check_base(
    period: float, stale_periods: float, stuck_samples: int, max_step: float | None, seq_bits: int
) -> None:
    """Refuse parameters that would divide by zero or never fire (ValueError naming them)."""
    if isinstance(period, bool) or not (isinstance(period, int | float) and period > 0):
        raise ValueError(f"period: got {period!r}, expected a number of seconds > 0")
    if not math.isfinite(period):
        raise ValueError(f"period: got {period!r}, expected a finite number of seconds")
    if isinstance(stale_periods, bool) or not isinstance(stale_periods, int | float):
        raise ValueError(f"stale_periods: got {stale_periods!r}, expected a number >= 1")
    if not (math.isfinite(stale_periods) and stale_periods >= 1):
        raise ValueError(f"stale_periods: got {stale_periods!r}, expected a finite number >= 1")
    if isinstance(stuck_samples, bool) or not isinstance(stuck_samples, int) or stuck_samples < 0:
        raise ValueError(f"stuck_samples: got {stuck_samples!r}, expected an integer >= 0")
    if max_step is not None and not (
        isinstance(max_step, int | float) and math.isfinite(max_step) and max_step > 0
    ):
        raise ValueError(f"max_step: got {max_step!r}, expected a finite number > 0 or None")
    if isinstance(seq_bits, bool) or not isinstance(seq_bits, int) or not 0 <= seq_bits <= 32:
        raise ValueError(f"seq_bits: got {seq_bits!r}, expected an integer in 0..32")


class DriverBase:
    """Shared implementation of `Driver` for sampled channels.

    period: the channel's nominal sample period (clock s); stale_periods: silence, in periods,
    after which a channel is stale; stuck_samples: identical raw values in a row that count as a
    stuck channel (0: never); max_step: largest plausible change between two samples in SI units
    (None: no check); seq_bits: width of the frames' sequence counter (0: none).
    """

    REANCHOR = 5  # samples that must agree before a suspect channel is trusted again

    def __init__(
        self,
        name: str,
        channels: tuple[str, ...],
        clock: Clock,
        *,
        period: float,
        stale_periods: float = 5.0,
        stuck_samples: int = 0,
        max_step: float | None = None,
        seq_bits: int = 8,
        unit: str,
    ) -> None:
        """unit: the SI unit of every channel's value ("m", "rad"), carried by each Reading."""
        _check_base(period, stale_periods, stuck_samples, max_step, seq_bits)
        self.name = name
        self.channels = channels
        self.unit = unit
        self.clock = clock
        self.period = float(period)
        self.stale_periods = float(stale_periods)
        self.stuck_samples = stuck_samples
        self.max_step = max_step
        self.seq_bits = seq_bits
        self.stale_limit = self.stale_periods * self.period
        self.check_interval = max(self.period, self.stale_limit / 10.0)
        self._health = {ch: ChannelHealth() for ch in channels}
        self._latest: dict[str, Reading | ReadingBlock] = {}  # a block: its last reading
        self._readers: list[asyncio.Queue[Any]] = []
        self._block_readers: set[int] = set()  # the queues that take a ReadingBlock whole
        self._listeners: list[asyncio.Queue[HealthEvent]] = []
        self._warned: set[int] = set()
        self._watchdog: asyncio.Task[None] | None = None
        self._count_from = 0.0  # clock time silence is counted from when nothing came since
        self._transport_down = False
        self.next_deadline = -math.inf  # see `evidence`; -inf: recompute at the next frame
        self._first_evidence: float | None = None  # source time of the first frame since start

    # -- the Driver protocol -----------------------------------------------------------------
    def subscribe(self, maxsize: int = 0, *, blocks: bool = False) -> asyncio.Queue[Any]:
        """A queue of this driver's readings; `blocks`: readings taken together (a replay's
        batch path) come as one `ReadingBlock`, else each comes as a `Reading`."""
        q: asyncio.Queue[Any] = asyncio.Queue(maxsize)
        self._readers.append(q)
        if blocks:
            self._block_readers.add(id(q))
        return q

    def events(self, maxsize: int = 0) -> asyncio.Queue[HealthEvent]:
        q: asyncio.Queue[HealthEvent] = asyncio.Queue(maxsize)
        self._listeners.append(q)
        return q

    def latest(self, channel: str) -> Reading | None:
        """The last reading of channel; marked invalid if the channel has gone stale or lost its
        transport since."""
        r = self._latest.get(channel)
        if r is None:
            return None
        if isinstance(r, ReadingBlock):
            r = self._latest[channel] = r.last()
        h = self._health[channel]
        if r.valid and h.status in ("stale", "disconnected"):
            return dataclasses.replace(r, valid=False, status=h.status)
        return r

    def health(self) -> dict[str, dict[str, Any]]:
        """Per channel: status, rate (per second of source time), counters of samples and of
        every kind of problem, and `t_last`, the source time of the last sample (None before)."""
        return {
            ch: {
                "status": h.status,
                "rate_hz": h.rate(),
                "samples": h.samples,
                "valid_samples": h.valid_samples,
                "t_last": h.last_source,
                "gaps": h.gaps,
                "missed": h.missed,
                "duplicates": h.duplicates,
                "parse_errors": h.parse_errors,
                "partial_lines": h.partial_lines,
                "faults": h.faults,
                "stale_events": h.stale_events,
                "dropped_readings": h.dropped_readings,
                "dropped_events": h.dropped_events,
            }
            for ch, h in self._health.items()
        }

    async def open(self) -> None:
        self._count_from = self.clock.now()
        self._first_evidence = None
        self.next_deadline = -math.inf
        self._watchdog = asyncio.get_running_loop().create_task(
            self._watch(), name=f"watchdog:{self.name}"
        )

    async def close(self) -> None:
        if self._watchdog is not None:
            self._watchdog.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._watchdog
            self._watchdog = None

    # -- for subclasses --------------------------------------------------------------------------
    def _refused(self, q: asyncio.Queue[Any], what: str) -> None:
        if id(q) not in self._warned:
            self._warned.add(id(q))
            log.warning(
                "%s: a subscriber's queue of %s is full; what it refuses is counted in health()",
                self.name,
                what,
            )

    def _emit(self, ev: HealthEvent) -> None:
        log.debug("%s", ev)
        for q in self._listeners:
            try:
                q.put_nowait(ev)
            except asyncio.QueueFull:
                self._health[ev.channel].dropped_events += 1
                self._refused(q, "events")

    def _publish(self, r: Reading) -> None:
        self._latest[r.channel] = r
        for q in self._readers:
            try:
                q.put_nowait(r)
            except asyncio.QueueFull:
                self._health[r.channel].dropped_readings += 1
                self._refused(q, "readings")

    def readers_waiting(self) -> bool:
        """Whether a task awaits a reading from one of this driver's queues (it is woken by
        every reading published; the runtime takes its readings when it looks, and is not)."""
        return any(getattr(q, "_getters", True) for q in self._readers)

    def _publish_block(self, block: ReadingBlock) -> None:
        """Publish valid readings of one channel taken together (`drivers.stream`): whole to the
        queues that take blocks, one by one to the others."""
        self._latest[block.channel] = block
        readings: list[Reading] | None = None
        for q in self._readers:
            if id(q) in self._block_readers:
                try:
                    q.put_nowait(block)
                except asyncio.QueueFull:
                    self._health[block.channel].dropped_readings += len(block)
                    self._refused(q, "readings")
                continue
            if readings is None:
                readings = block.readings()
            for r in readings:
                try:
                    q.put_nowait(r)
                except asyncio.QueueFull:
                    self._health[r.channel].dropped_readings += 1
                    self._refused(q, "readings")

    # -- the batch path of a replay (`drivers.stream`) ------------------------------------------
    def frame_streams(
        self, ids: np.ndarray, words: np.ndarray, dlc: np.ndarray
    ) -> list[ChannelStream] | None:
        """This driver's channels in a whole recorded stream of CAN frames (`ids`, payloads as
        little-endian uint64 `words`, lengths `dlc`), converted and checked ahead; None: this
        driver takes its frames one by one only."""
        return None

    def stream_resumes(self, s: ChannelStream, a: int) -> bool:
        """Whether the driver's own conversion state (beyond its channels' health) is the one
        the stream assumes before sample a (a counter's unwrapped count)."""
        return True

    def stream_taken(self, s: ChannelStream, k: int) -> None:
        """The driver's own conversion state after sample k of the stream (taken whole)."""

    def _set_status(self, ch: str, status: Status, t_clock: float, t_host: float) -> None:
        h = self._health[ch]
        if status == "ok" and h.status not in ("ok", "starting"):
            self._emit(Recovered(self.name, ch, t_clock, t_host, h.last_source, previous=h.status))
            self.next_deadline = -math.inf  # watched again
        h.status = status

    def _check_seq(
        self, ch: str, seq: int | None, t_clock: float, t_host: float, t_src: float
    ) -> bool:
        """Sequence check: a jump is reported (SequenceGap) and the frame is used; a repeat of the
        last number is reported (DuplicateFrame) and the frame is not used (False)."""
        h = self._health[ch]
        if seq is None or not self.seq_bits:
            return True
        if h.last_seq is not None:
            step = (seq - h.last_seq) % (1 << self.seq_bits)
            if step == 0:
                h.duplicates += 1
                self._emit(DuplicateFrame(self.name, ch, t_clock, t_host, t_src, seq=seq))
                return False
            if step != 1:
                h.gaps += 1
                h.missed += step - 1
                self._emit(SequenceGap(self.name, ch, t_clock, t_host, t_src, missed=step - 1))
        h.last_seq = seq
        return True

    def _sample(
        self,
        ch: str,
        value: float,
        raw: Any,
        t_clock: float,
        t_host: float,
        *,
        seq: int | None = None,
        fault: str | None = None,
        t_source: float | None = None,
    ) -> Reading | None:
        """Record one converted sample of channel ch and publish it with its validity; a
        duplicated frame is counted and reported but not published (None)."""
        t_src = t_clock if t_source is None else t_source
        if not self._check_seq(ch, seq, t_clock, t_host, t_src):
            return None
        h = self._health[ch]
        h.count(t_clock, t_src)
        status: Status = "ok"
        if fault:
            h.faults += 1
            if h.status != "fault":
                self._emit(DeviceFault(self.name, ch, t_clock, t_host, t_src, detail=fault))
            status = "fault"
        if raw == h.last_raw:
            h.same_raw += 1
        else:
            h.same_raw = 0
        h.last_raw = raw
        if status == "ok" and self.stuck_samples and h.same_raw >= self.stuck_samples:
            if h.same_raw == self.stuck_samples:
                self._emit(StuckValue(self.name, ch, t_clock, t_host, t_src, samples=h.same_raw))
            status = "fault"
        was_suspect = h.suspect > 0
        if status == "ok" and self.max_step is not None and not self._plausible(h, value):
            if not was_suspect and h.suspect:
                step = abs(value - (h.last_good or 0.0))
                self._emit(NoiseBurst(self.name, ch, t_clock, t_host, t_src, step=step))
            status = "fault"
        h.last_value = value
        self._set_status(ch, status, t_clock, t_host)
        valid = status == "ok"
        if valid:
            h.valid_samples += 1
            h.last_good = value
        r = Reading(
            self.name, ch, float(value), raw, t_clock, t_host, valid, status, t_src, self.unit
        )
        self._publish(r)
        return r

    def _plausible(self, h: ChannelHealth, value: float) -> bool:
        """Step check against the last valid value.

        A sample more than max_step away makes the channel suspect: it stays invalid until
        REANCHOR samples in a row are plausible again (so a noise burst's samples that happen to
        land near the truth are not let through), or until REANCHOR samples in a row agree with
        each other at a new level (a real step, which is then accepted).
        """
        assert self.max_step is not None
        if h.last_good is None:
            return True
        if abs(value - h.last_good) <= self.max_step:
            h.consistent = 0
            if h.suspect:
                h.suspect -= 1
            return h.suspect == 0
        h.implausible += 1
        if h.last_value is not None and abs(value - h.last_value) <= self.max_step:
            h.consistent += 1
        else:
            h.consistent = 0
        if h.consistent >= self.REANCHOR:
            h.implausible = h.consistent = h.suspect = 0
            return True
        h.suspect = self.REANCHOR
        return False

    def _parse_error(
        self, ch: str, text: str, t_clock: float, t_host: float, *, partial: bool = False
    ) -> None:
        h = self._health[ch]
        h.parse_errors += 1
        if partial:
            h.partial_lines += 1
        self._emit(
            ParseError(self.name, ch, t_clock, t_host, t_clock, text=text[:80], partial=partial)
        )

    def on_transport_down(self, detail: str, t_clock: float, t_host: float) -> None:
        self._transport_down = True
        for ch in self.channels:
            self._health[ch].status = "disconnected"
            self._emit(TransportDown(self.name, ch, t_clock, t_host, detail=detail))

    def on_transport_up(self, t_clock: float, t_host: float) -> None:
        """The transport is back; channels recover with their next valid sample, and silence is
        counted from now (a channel that stays silent goes stale)."""
        self._transport_down = False
        self._count_from = max(self._count_from, t_clock)
        self._first_evidence = None
        self.next_deadline = -math.inf

    def _transport_time(self, attr: str) -> float | None:
        """A clock time the driver's transport keeps (`last_rx`: its last receipt; `heard`: the
        time until which it had nothing more); None when it keeps none."""
        value = getattr(getattr(self, "transport", None), attr, None)
        return value if isinstance(value, float) else None

    def _watched(self) -> list[tuple[str, ChannelHealth]]:
        """Channels that can go stale now: not stale already, not on a transport that is down."""
        return [
            (ch, h)
            for ch, h in self._health.items()
            if h.status != "stale" and not (h.status == "disconnected" and self._transport_down)
        ]

    def _declare_stale(self, ch: str, ev: Stale) -> None:
        h = self._health[ch]
        h.status = "stale"
        h.stale_events += 1
        self._emit(ev)

    def _base(self, h: ChannelHealth) -> float:
        """Source time a channel's silence is counted from: its last sample, or for a channel
        that never delivered, the first frame its transport brought since the driver started."""
        if h.last_source is not None:
            return h.last_source
        return self._first_evidence if self._first_evidence is not None else math.inf

    def deadline(self) -> float:
        """The source time after which some watched channel is stale unless it delivers (inf:
        none can be)."""
        bases = [self._base(h) for _, h in self._watched()]
        return min(bases) + self.stale_limit if bases else math.inf

    def evidence(self, t_source: float, t_clock: float, t_host: float) -> float:
        """The transport received a frame taken at `t_source`: every watched channel whose last
        sample is older than that by more than the limit is stale (silence proven in source
        time, whatever this host's delay). Returns the new deadline; a transport calls this
        only for frames later than `next_deadline`, which the driver lowers to -inf whenever a
        channel is watched again."""
        if self._watchdog is None:
            return -math.inf  # not open: nothing is watched yet
        if self._first_evidence is None:
            self._first_evidence = t_source
        for ch, h in self._watched():
            base = self._base(h)
            if t_source - base > self.stale_limit:
                ev = Stale(
                    self.name,
                    ch,
                    t_clock,
                    t_host,
                    t_source,
                    periods=(t_source - base) / self.period,
                    silent_since=base,
                    until=t_source,
                )
                self._declare_stale(ch, ev)
        return self.deadline()

    def _check_stale(self, now: float, late: float) -> None:
        """One watchdog check at clock time `now`, run `late` clock seconds after its schedule:
        the transport as a whole has been silent (nothing received) for more than the limit, as
        far as it has listened (`heard`; `now` for a transport that does not say)."""
        if late > self.stale_limit / 2:
            # this process was not running: frames may be waiting, and a device in this process
            # (a simulator) was not running either; silence is counted afresh
            self._count_from = now
            self.next_deadline = -math.inf
            return
        last_rx = self._transport_time("last_rx")
        heard = self._transport_time("heard")
        # what is known to have been silent: up to when the check was due (a late check knows
        # nothing of the time it was not running), and no further than the transport listened
        until = now - late if heard is None else min(heard, now - late)
        quiet_since = max(last_rx if last_rx is not None else -math.inf, self._count_from)
        for ch, h in self._watched():
            since = max(h.last_clock if h.last_clock is not None else -math.inf, quiet_since)
            silent = until - since
            if silent > self.stale_limit:
                ev = Stale(
                    self.name,
                    ch,
                    now,
                    time.time(),
                    None,
                    periods=silent / self.period,
                    silent_since=since,
                    until=until,
                    late=late,
                )
                self._declare_stale(ch, ev)

    async def _watch(self) -> None:
        """Run `_check_stale` every `check_interval`, on a fixed schedule of clock time; on a
        stepped clock, over a replayed transport that hears no gaps, the checks that cannot
        find a silence are passed over (`_skip`)."""
        due = self.clock.now() + self.check_interval
        skipping = (
            getattr(self.clock, "stepped", False)
            and getattr(getattr(self, "transport", None), "heard_gaps", True) is False
        )
        while True:
            skip = self._skip(due) if skipping else None
            if skip is None:
                await self.clock.sleep(due - self.clock.now())
            else:
                due, at = skip
                await _sleep_until(at)
            now = self.clock.now()
            self._check_stale(now, max(0.0, now - due))
            due += self.check_interval
            if due <= now:  # a stall: the checks that were due are gone, count from here
                due = now + self.check_interval

    def _skip(self, due: float) -> tuple[float, float] | None:
        """On a stepped clock, over a transport that says nothing of what it heard (a replay of
        a run recorded in real time): the last of the checks from `due` on that cannot find a
        silence, as (its due time, the loop time it runs at) - the ones before it are passed
        over, it runs (finding nothing), and the one after it runs as usual; None when there is
        none to pass over. A check cannot find one when no watched channel has been silent for
        more than the limit by its time, as far as the transport heard: such a transport hears
        only what it delivers (`heard` is its last delivery), so a silence is measured up to the
        check's time or that delivery, and what arrives meanwhile only shortens silences (a
        channel watched again has just delivered); with no channel watched, at most as many
        checks as fit in the limit are passed over. The loop's time is followed step by step as
        `SteppedClock.sleep` and `asyncio.sleep` move it, so that every check runs at the time
        and with the lateness it would have had."""
        clock: Any = self.clock
        loop, t0 = clock.loop, clock._t0
        last_rx = self._transport_time("last_rx")
        heard = self._transport_time("heard")
        heard_until = heard if heard is not None else math.inf
        quiet_since = max(last_rx if last_rx is not None else -math.inf, self._count_from)
        since = min(
            (
                max(h.last_clock if h.last_clock is not None else -math.inf, quiet_since)
                for _, h in self._watched()
            ),
            default=math.inf,
        )
        most = max(1, int(self.stale_limit / self.check_interval))
        passed: tuple[float, float] | None = None
        at = loop.time()
        for k in range(1000):
            dt = due - (at - t0)
            if dt <= 0:
                return passed
            at = at + max(dt, math.ulp(at))
            now = at - t0
            late = max(0.0, now - due)
            until = min(heard_until, now - late)
            if late > self.stale_limit / 2 or until - since > self.stale_limit:
                return passed
            if not math.isfinite(since) and k >= most:
                return passed
            passed = (due, at)
            if due + self.check_interval <= now:
                return passed
            due += self.check_interval
        return passed


async def _sleep_until(at: float) -> None:
    """Sleep until the running loop's time is `at` (as `asyncio.sleep` does until its own)."""
    loop = asyncio.get_running_loop()
    future = loop.create_future()
    handle = loop.call_at(at, _wake, future)
    try:
        await future
    finally:
        handle.cancel()


def _wake(future: asyncio.Future[None]) -> None:
    if not future.done():
        future.set_result(None)
