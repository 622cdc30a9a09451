"""The driver protocol and the machinery its implementations share: subscribers, latest values,
per-channel health with staleness, sequence, stuck-value and step checks.

A driver is anything that matches `Driver` (a runtime-checkable Protocol). `DriverBase` is the
common implementation: a subclass converts its frames or bytes and calls `_sample`, and the base
decides validity. A value is valid only when it is fresh, its frame carried no fault, its
sequence counter did not jump, and it passed the stuck and step checks.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import time
from typing import Any, Protocol, runtime_checkable

from drivers.clock import Clock
from drivers.events import (
    DeviceFault,
    HealthEvent,
    NoiseBurst,
    ParseError,
    Reading,
    Recovered,
    SequenceGap,
    Stale,
    Status,
    StuckValue,
    TransportDown,
)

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
    first_clock: float | None = None
    samples: int = 0
    valid_samples: int = 0
    gaps: int = 0
    missed: int = 0
    parse_errors: int = 0
    faults: int = 0
    stale_events: int = 0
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

    def count(self, t_clock: float) -> None:
        """Count a sample; the rate is measured over windows of one clock second."""
        self.samples += 1
        if self.first_clock is None:
            self.first_clock = self.window_start = t_clock
        self.last_clock = t_clock
        assert self.window_start is not None
        if t_clock - self.window_start >= 1.0:
            self.window_rate = (self.samples - self.window_samples) / (t_clock - self.window_start)
            self.window_start, self.window_samples = t_clock, self.samples

    def rate(self) -> float:
        """Samples per clock second over the last full window (since the first sample before)."""
        if self.window_rate is not None:
            return self.window_rate
        if self.samples < 2 or self.last_clock is None or self.first_clock is None:
            return 0.0
        span = self.last_clock - self.first_clock
        return (self.samples - 1) / span if span > 0 else 0.0


class DriverBase:
    """Shared implementation of `Driver` for sampled channels.

    period: the channel's nominal sample period (clock s); stale_periods: silence, in periods,
    after which a channel is stale; stuck_samples: identical raw values in a row that count as a
    stuck channel (0: never); max_step: largest plausible change between two samples in SI units
    (None: no check); seq_bits: width of the frames' sequence counter (0: none).
    """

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
    ) -> None:
        self.name = name
        self.channels = channels
        self.clock = clock
        self.period = period
        self.stale_periods = stale_periods
        self.stuck_samples = stuck_samples
        self.max_step = max_step
        self.seq_bits = seq_bits
        self._health = {ch: ChannelHealth() for ch in channels}
        self._latest: dict[str, Reading] = {}
        self._readers: list[asyncio.Queue[Reading]] = []
        self._listeners: list[asyncio.Queue[HealthEvent]] = []
        self._watchdog: asyncio.Task[None] | None = None
        self.dropped_readings = 0

    # -- the Driver protocol -----------------------------------------------------------------
    def subscribe(self, maxsize: int = 0) -> asyncio.Queue[Reading]:
        q: asyncio.Queue[Reading] = asyncio.Queue(maxsize)
        self._readers.append(q)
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
        h = self._health[channel]
        if r.valid and h.status in ("stale", "disconnected"):
            return dataclasses.replace(r, valid=False, status=h.status)
        return r

    def health(self) -> dict[str, dict[str, Any]]:
        return {
            ch: {
                "status": h.status,
                "rate_hz": h.rate(),
                "samples": h.samples,
                "valid_samples": h.valid_samples,
                "gaps": h.gaps,
                "missed": h.missed,
                "parse_errors": h.parse_errors,
                "faults": h.faults,
                "stale_events": h.stale_events,
            }
            for ch, h in self._health.items()
        }

    async def open(self) -> None:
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
    def _emit(self, ev: HealthEvent) -> None:
        log.debug("%s", ev)
        for q in self._listeners:
            with contextlib.suppress(asyncio.QueueFull):
                q.put_nowait(ev)

    def _publish(self, r: Reading) -> None:
        self._latest[r.channel] = r
        for q in self._readers:
            try:
                q.put_nowait(r)
            except asyncio.QueueFull:
                self.dropped_readings += 1

    def _set_status(self, ch: str, status: Status, t_clock: float, t_host: float) -> None:
        h = self._health[ch]
        if status == "ok" and h.status not in ("ok", "starting"):
            self._emit(Recovered(self.name, ch, t_clock, t_host, previous=h.status))
        h.status = status

    def _check_seq(self, ch: str, seq: int | None, t_clock: float, t_host: float) -> bool:
        """False (and a SequenceGap event) when frames were lost before this one."""
        h = self._health[ch]
        if seq is None or not self.seq_bits:
            return True
        ok = True
        if h.last_seq is not None:
            step = (seq - h.last_seq) % (1 << self.seq_bits)
            if step != 1:
                missed = (step - 1) % (1 << self.seq_bits)
                h.gaps += 1
                h.missed += missed
                self._emit(SequenceGap(self.name, ch, t_clock, t_host, missed=missed))
                ok = False
        h.last_seq = seq
        return ok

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
    ) -> Reading:
        """Record one converted sample of channel ch and publish it with its validity."""
        h = self._health[ch]
        h.count(t_clock)
        self._check_seq(ch, seq, t_clock, t_host)  # lost frames are reported; this one is fresh
        status: Status = "ok"
        if fault:
            h.faults += 1
            if h.status != "fault":
                self._emit(DeviceFault(self.name, ch, t_clock, t_host, detail=fault))
            status = "fault"
        if raw == h.last_raw:
            h.same_raw += 1
        else:
            h.same_raw = 0
        h.last_raw = raw
        if status == "ok" and self.stuck_samples and h.same_raw >= self.stuck_samples:
            if h.same_raw == self.stuck_samples:
                self._emit(StuckValue(self.name, ch, t_clock, t_host, samples=h.same_raw))
            status = "fault"
        was_suspect = h.suspect > 0
        if status == "ok" and self.max_step is not None and not self._plausible(h, value):
            if not was_suspect and h.suspect:
                step = abs(value - (h.last_good or 0.0))
                self._emit(NoiseBurst(self.name, ch, t_clock, t_host, step=step))
            status = "fault"
        h.last_value = value
        self._set_status(ch, status, t_clock, t_host)
        valid = status == "ok"
        if valid:
            h.valid_samples += 1
            h.last_good = value
        r = Reading(self.name, ch, float(value), raw, t_clock, t_host, valid, status)
        self._publish(r)
        return r

    REANCHOR = 5  # samples that must agree before a suspect channel is trusted again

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

    def _parse_error(self, ch: str, text: str, t_clock: float, t_host: float) -> None:
        self._health[ch].parse_errors += 1
        self._emit(ParseError(self.name, ch, t_clock, t_host, text=text[:80]))

    def on_transport_down(self, detail: str, t_clock: float, t_host: float) -> None:
        for ch in self.channels:
            self._health[ch].status = "disconnected"
            self._emit(TransportDown(self.name, ch, t_clock, t_host, detail=detail))

    def on_transport_up(self, t_clock: float, t_host: float) -> None:
        """The transport is back; channels recover with their next valid sample."""

    async def _watch(self) -> None:
        """Mark channels stale after `stale_periods` periods of silence (checked every period)."""
        limit = self.stale_periods * self.period
        while True:
            await self.clock.sleep(self.period)
            now = self.clock.now()
            for ch, h in self._health.items():
                if h.last_clock is None or h.status in ("stale", "disconnected"):
                    continue
                silent = now - h.last_clock
                if silent > limit:
                    h.status = "stale"
                    h.stale_events += 1
                    self._emit(Stale(self.name, ch, now, time.time(), periods=silent / self.period))
