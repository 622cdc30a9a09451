"""Waits in the host's real time, on any event loop: the telemetry's timeouts and backoff.

A broker keeps real time, whatever the rig's clock does. On an ordinary loop the loop's time is
real time and these are `asyncio.sleep` and `asyncio.wait_for`. On the stepped clock's loop
(`drivers.stepped`) the loop's time jumps ahead whenever it only waits for timers, so a loop
timeout would expire in a fraction of the real time it names; there, these poll `time.monotonic`
every `POLL` loop seconds instead. The stepped loop is not held back (its time keeps jumping),
so waiting for the broker never slows the campaign down.

Not done here: holding the stepped loop to real time when nothing else runs on it (the caller
does that with `drivers.stepped.holding`, or the loop would spin through its polls).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Awaitable
from typing import TypeVar

from drivers.stepped import stepped_loop

T = TypeVar("T")

POLL = 0.02  # loop seconds between looks at the real clock, on a stepped loop


async def sleep(seconds: float) -> None:
    """Sleep `seconds` of real time."""
    if stepped_loop() is None:
        await asyncio.sleep(max(seconds, 0.0))
        return
    deadline = time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        await asyncio.sleep(min(POLL, left))


async def within(aw: Awaitable[T], seconds: float) -> T:
    """The result of `aw`, or TimeoutError after `seconds` of real time (`aw` is then cancelled
    and awaited). Cancelling the caller cancels `aw`."""
    if stepped_loop() is None:
        return await asyncio.wait_for(aw, seconds)
    task = asyncio.ensure_future(aw)
    deadline = time.monotonic() + seconds
    expired = False
    try:
        while not task.done():
            left = deadline - time.monotonic()
            if left <= 0:
                expired = True
                break
            await asyncio.wait({task}, timeout=min(POLL, left))
    finally:
        if not task.done():
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
    if expired and task.cancelled():
        raise TimeoutError(f"no answer within {seconds:g} s")
    return task.result()
