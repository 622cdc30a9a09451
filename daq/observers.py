"""What a campaign run tells the outside world as it goes: the seam for telemetry and displays.

A `RunObserver` is told of every event the run records (driver health events and runtime
events: start, fault, retry, pause, guard stop, adapt, stop...) and of every completed posture
with the progress after it. Observers are called in the event loop, synchronously, and must not
block or raise: one that needs to do I/O (a broker) queues the message and returns; an exception
from an observer is logged and the observer is dropped, the run goes on.

An observer that has something of its own to record in the run (a telemetry client's dropped
messages) defines `attach(record)`: it is given the runtime's `event(kind, source, detail)`,
which records an /events row and tells every observer of it, itself included (so it must not
record from inside its own `on_event` of that row).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from typing import Any, Protocol, runtime_checkable

log = logging.getLogger(__name__)


@runtime_checkable
class RunObserver(Protocol):
    def on_event(self, event: Mapping[str, Any]) -> None:
        """An event row as recorded in /events (t_clock, t_host, kind, source, posture, detail)."""

    def on_posture(self, row: Mapping[str, Any], progress: Any) -> None:
        """A posture row as recorded in /postures, and the run's Progress after it."""


class Observers:
    """The observers of one run; a failing one is logged once and dropped."""

    def __init__(
        self,
        observers: list[RunObserver] | None = None,
        record: Callable[[str, str, str], None] | None = None,
    ) -> None:
        self.items: list[RunObserver] = list(observers or [])
        if record is not None:
            for obs in self.items:
                attach = getattr(obs, "attach", None)
                if attach is not None:
                    attach(record)

    def _call(self, name: str, *args: Any) -> None:
        for obs in list(self.items):
            try:
                getattr(obs, name)(*args)
            except Exception:
                log.exception("run observer %r failed and was dropped", obs)
                self.items.remove(obs)

    def event(self, event: Mapping[str, Any]) -> None:
        self._call("on_event", event)

    def posture(self, row: Mapping[str, Any], progress: Any) -> None:
        self._call("on_posture", row, progress)
