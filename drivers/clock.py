"""Clocks: every timeout, period and timestamp of the runtime is written in clock time.

`RealClock` is the host's monotonic time; `ScaledClock` runs `speed` times faster (a simulated
rig and the runtime that drives it share one). Wall time (`time.time()`) is logged beside clock
time but never used for timing.
"""

from __future__ import annotations

import asyncio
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
