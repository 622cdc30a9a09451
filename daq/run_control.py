"""Requests from outside a running campaign (remote commands): pause, resume, abort.

The runtime looks at its `RunControl` at every posture boundary: a pause holds the run there
(the axes stand at the last posture, nothing is measured) until resumed; an abort stops the run
as a fault whose policy is `abort` does (exit status 3, everything acquired kept, resumable).
Requests are made in the event loop (a telemetry client's message handler). Not modelled: a
pause in the middle of a move or an acquisition (the request waits for the boundary).
"""

from __future__ import annotations

import asyncio


class RunControl:
    def __init__(self) -> None:
        self._running = asyncio.Event()
        self._running.set()
        self.abort_reason: str | None = None

    @property
    def paused(self) -> bool:
        return not self._running.is_set()

    def pause(self) -> None:
        self._running.clear()

    def resume(self) -> None:
        self._running.set()

    def abort(self, reason: str = "abort requested") -> None:
        self.abort_reason = reason
        self._running.set()  # a paused run wakes to stop

    async def boundary(self) -> None:
        """Wait while paused; returns at once otherwise."""
        await self._running.wait()
