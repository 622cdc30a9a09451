"""The stepped clock: deterministic simulated time that runs as fast as the machine allows.

`SteppedLoop` is an asyncio event loop whose `time()` is simulated: whenever the loop has
nothing to do but wait for a timer, the time jumps to that timer instead of sleeping. Every
`asyncio.sleep`, `wait_for` and timeout of code on this loop is therefore in simulated seconds,
and `SteppedClock` (the Clock of DESIGN.md 4b) reads and sleeps in that time. The simulated rig,
the drivers and the runtime share one loop, so they share one time.

Before it jumps, the loop makes sure nothing could still happen at the present instant:
- its descriptors are polled (select with no wait): a pty's bytes, the self-pipe of a signal;
- its pollers are called: a transport on an in-process bus (python-can's virtual bus has no file
  descriptor) registers one that hands waiting frames to the loop (`add_poller`);
- an expected answer is waited for in real time (`expect_io`): bytes written to a pty reach the
  other side through the kernel's tty layer a few microseconds later, not at once (on a loaded
  host, tens of milliseconds: the wait ends when they arrive, at most EXPECT_IO_WAIT);
- while an answer from a thread is awaited (`hold`), the time follows the host's real time
  instead of jumping, so that a timeout does not fire only because nothing else was scheduled.

What it does not do: follow anything outside the process. A peer in another process (a
simulator behind a socket, real hardware) keeps real time, so the stepped clock serves only a
rig simulated in this process; `daq run` refuses it for the other back-ends.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import selectors
import time
from collections.abc import Callable, Iterator
from typing import Any

EXPECT_IO_WAIT = 0.05  # real seconds at most to wait for an expected answer on a descriptor
HOLD_SLICE = 0.01  # real seconds per wait while an answer from a thread is awaited


class _SteppingSelector(selectors.DefaultSelector):  # type: ignore[misc,valid-type]
    """The loop's selector: instead of sleeping until the next timer, advance the loop's time."""

    def __init__(self) -> None:
        super().__init__()
        self.loop: SteppedLoop | None = None

    def select(self, timeout: float | None = None) -> list:
        events = super().select(0)
        loop = self.loop
        if events and loop is not None:
            loop.io_expected = False  # (an unrelated descriptor may clear it: a wait is missed)
        if events or timeout == 0 or loop is None:
            return events
        if any([poll() for poll in loop.pollers]):  # every poller runs, each may deliver
            return []
        if loop.io_expected:
            loop.io_expected = False
            events = super().select(
                EXPECT_IO_WAIT if timeout is None else min(timeout, EXPECT_IO_WAIT)
            )
            if events:
                return events
        if loop.holds or timeout is None:
            start = time.monotonic()
            wait = HOLD_SLICE if timeout is None else min(timeout, HOLD_SLICE)
            events = super().select(wait if loop.holds else None)
            loop.advance(time.monotonic() - start)
            return events
        loop.jump(timeout)
        return []


class SteppedLoop(asyncio.SelectorEventLoop):
    """An event loop on simulated time (see the module's docstring); starts at time 0."""

    def __init__(self) -> None:
        selector = _SteppingSelector()
        self._now = 0.0
        self.pollers: list[Callable[[], int]] = []
        self.io_expected = False
        self.holds = 0
        self.jumps = 0
        super().__init__(selector)
        selector.loop = self

    def time(self) -> float:
        return self._now

    # asyncio runs every timer due within its clock's resolution (1 ns) at once, early: on
    # simulated time that would make a run's times depend on which other timers stopped the
    # loop nearby. Here a timer runs at its own time exactly (the resolution is one ulp of now).
    @property
    def _clock_resolution(self) -> float:
        return math.ulp(self._now)

    @_clock_resolution.setter
    def _clock_resolution(self, value: float) -> None:
        pass  # set by the base class; the property above decides

    def advance(self, dt: float) -> None:
        if dt > 0:
            self._now += dt
            self.jumps += 1

    def jump(self, timeout: float) -> None:
        """Move the time to the next timer, `timeout` from now: to that timer's time exactly
        (`now + (when - now)` may miss `when` by a rounding), so that the times of a run do
        not depend on the jumps that led there."""
        scheduled = getattr(self, "_scheduled", None)
        if scheduled:
            when = scheduled[0].when()
            if when > self._now and abs(when - (self._now + timeout)) <= 1e-9 * max(1.0, when):
                self._now = when
                self.jumps += 1
                return
        self.advance(timeout)

    def advance_to(self, t: float) -> None:
        """Move the time forward to `t` (a poller whose next delivery is due within the clock's
        resolution delivers at its own time exactly, as the loop runs a timer that close)."""
        if t > self._now:
            self._now = t

    def add_poller(self, poll: Callable[[], int]) -> None:
        """Call `poll()` before every jump of time; it returns how many things it delivered (it
        hands them to the loop with `call_soon`, and time does not move while it delivers)."""
        self.pollers.append(poll)

    def remove_poller(self, poll: Callable[[], int]) -> None:
        with contextlib.suppress(ValueError):
            self.pollers.remove(poll)

    def expect_io(self) -> None:
        """Something was written that a descriptor of this loop will receive: before the next
        jump, wait for it (at most EXPECT_IO_WAIT real seconds)."""
        self.io_expected = True

    @contextlib.contextmanager
    def hold(self) -> Iterator[None]:
        """While inside, time follows real time: an answer from a thread is awaited."""
        self.holds += 1
        try:
            yield
        finally:
            self.holds -= 1


class FixedWallMap:
    """The stamps of a stepped clock: the wall time a frame would have had if the run had kept
    real time from its start (a fixed offset; the host's wall clock does not enter). `offset`
    (default: the wall time now) and `speed` (clock seconds a wall second) give another run's
    map: a replay's clock stamps as the original run's did."""

    def __init__(self, clock: Any, offset: float | None = None, speed: float = 1.0) -> None:
        self.clock = clock
        self._offset = time.time() if offset is None else float(offset)
        self.speed = float(speed)

    def wall_of(self, t_clock: float) -> float:
        if self.speed == 1.0:
            return self._offset + t_clock
        return self._offset + t_clock / self.speed

    def clock_of(self, t_wall: float) -> float:
        if self.speed == 1.0:
            return t_wall - self._offset
        return (t_wall - self._offset) * self.speed

    def age(self, stamp: float) -> float:
        """Seconds (in stamp terms) since a stamp was taken."""
        return self.clock.now() - self.clock_of(stamp)


class SteppedClock:
    """The Clock of a SteppedLoop: its time, from 0 when the clock is made.

    `speed` is 1: a duration in clock seconds is the same number of the loop's seconds (code
    that converts a clock duration into a loop timeout divides by it).
    """

    speed = 1.0
    stepped = True

    def __init__(
        self,
        loop: SteppedLoop | None = None,
        wall: tuple[float, float] | None = None,
        start: float = 0.0,
    ) -> None:
        """wall: (offset, speed) of another run's wall map (a replay's), else from now; start:
        the clock's reading now (a replay's: when the original's runtime started)."""
        loop = loop or asyncio.get_running_loop()
        if not isinstance(loop, SteppedLoop):
            raise TypeError("a stepped clock needs a SteppedLoop")
        self.loop = loop
        self._t0 = loop.time() - start
        self.wall_map = FixedWallMap(self, *wall) if wall else FixedWallMap(self)

    def loop_time(self, t_clock: float) -> float:
        """The loop's time at which this clock reads `t_clock` (for `loop.call_at`)."""
        return t_clock + self._t0

    def now(self) -> float:
        return self.loop.time() - self._t0

    def reading_at(self, t_clock: Any) -> Any:
        """What `now()` reads once the loop's time is `loop_time(t_clock)` (the same number, or
        one rounding away); element-wise for an array."""
        return self.loop_time(t_clock) - self._t0

    async def sleep(self, dt: float) -> None:
        """Sleep dt clock seconds; a positive dt too small to move the loop's time moves it by
        one step of its resolution, so that a caller waiting for a deadline always gets there."""
        if dt > 0:
            dt = max(dt, math.ulp(self.loop.time()))
        await asyncio.sleep(max(dt, 0.0))

    def expect_io(self) -> None:
        self.loop.expect_io()


def stepped_loop(loop: asyncio.AbstractEventLoop | None = None) -> SteppedLoop | None:
    """The running loop if it is a SteppedLoop, else None."""
    loop = loop or asyncio.get_running_loop()
    return loop if isinstance(loop, SteppedLoop) else None


@contextlib.contextmanager
def holding(loop: asyncio.AbstractEventLoop) -> Iterator[None]:
    """`SteppedLoop.hold` on a stepped loop; nothing on any other."""
    if isinstance(loop, SteppedLoop):
        with loop.hold():
            yield
    else:
        yield
