"""Clocks: every timeout, period and timestamp of the runtime is written in clock time.

`RealClock` is the host's monotonic time; `ScaledClock` runs `speed` times faster (a simulated
rig and the runtime that drives it share one). Wall time (`time.time()`) is logged beside clock
time but never used for timing.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    """What timing code needs: the time now, and a sleep of a duration, both in clock seconds."""

    speed: float

    def now(self) -> float: ...

    async def sleep(self, dt: float) -> None: ...


class ScaledClock:
    """Monotonic host time scaled by `speed` (1.0 is real time), starting at 0 when created."""

    def __init__(self, speed: float = 1.0) -> None:
        if not speed > 0:
            raise ValueError(f"clock speed must be positive, got {speed}")
        self.speed = float(speed)
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.speed

    async def sleep(self, dt: float) -> None:
        await asyncio.sleep(max(dt, 0.0) / self.speed)


class RealClock(ScaledClock):
    """Real time: a ScaledClock of speed 1."""

    def __init__(self) -> None:
        super().__init__(1.0)


class WallMap:
    """Between a clock's time and the host's wall time (`time.time()`), for frame timestamps.

    The offset is measured by reading the clock, the wall time and the clock again, keeping the
    tightest of a few tries, so a thread switch between the reads does not enter it; it is
    measured afresh every `refresh` wall seconds to follow adjustments of the wall clock. Not
    modelled: a wall clock stepped between two refreshes (its frames' times are off by the step
    until the next one).
    """

    TRIES = 5

    def __init__(self, clock: Clock, refresh: float = 1.0) -> None:
        self.clock = clock
        self.refresh = refresh
        self._offset = 0.0  # wall - clock / speed
        self._measured = -math.inf
        self._measure()

    def _measure(self) -> None:
        best = math.inf
        for _ in range(self.TRIES):
            c1 = self.clock.now()
            w = time.time()
            c2 = self.clock.now()
            if c2 - c1 < best:
                best = c2 - c1
                self._offset = w - 0.5 * (c1 + c2) / self.clock.speed
        self._measured = time.monotonic()

    def _fresh(self) -> None:
        if time.monotonic() - self._measured > self.refresh:
            self._measure()

    def wall_of(self, t_clock: float) -> float:
        """The wall time at which the clock reads (or read) t_clock."""
        self._fresh()
        return self._offset + t_clock / self.clock.speed

    def clock_of(self, t_wall: float) -> float:
        """The clock time at wall time t_wall."""
        self._fresh()
        return (t_wall - self._offset) * self.clock.speed

    def age(self, stamp: float) -> float:
        """Wall seconds since a stamp was taken."""
        return time.time() - stamp


def wall_map(clock: Clock) -> WallMap:
    """The WallMap of a clock, kept on the clock so that everything using one clock shares one
    offset (made on first use; a clock that takes no attributes gets a fresh one each time). A
    clock that brings its own map (the stepped clock's fixed one) keeps it."""
    found = getattr(clock, "wall_map", None)
    if not callable(getattr(found, "wall_of", None)):
        found = WallMap(clock)
        with contextlib.suppress(AttributeError):
            clock.wall_map = found  # type: ignore[attr-defined]
    return found
