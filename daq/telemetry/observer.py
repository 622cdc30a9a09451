"""The run as telemetry: a `RunObserver` that turns the run's events and postures into messages.

Called synchronously in the event loop by the runtime (daq.observers): every call only builds a
small JSON document and puts it in the `Outbox`, which never blocks. It publishes the state
(retained: `running`, `paused` while the runtime holds at a pause, `stopped`, `complete`,
`failed`; `lost` is the broker's will), a posture summary and the progress after each posture
(ETA in real and in clock seconds, from this session's pace), each fault (the runtime's `fault`,
`GuardStop`, `InPositionTimeout` events and every driver health event) on `fault`, the other
events on `event`, and, when told, the final result.

What the telemetry itself did is recorded in the run through the runtime's `event()` (`attach`):
messages dropped from a full queue (kind `telemetry`, source `mqtt`, with the count since the
last such event and the total) and remote commands received, at the next event or posture the
runtime reports (never from inside a recording: the runtime's event() calls back here). Drops
after the runtime's last event cannot reach the file; the total is then only logged.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from typing import Any

from daq.telemetry import payloads
from daq.telemetry.config import MqttSettings
from daq.telemetry.outbox import Outbox

Record = Callable[[str, str, str], None]  # the runtime's event(kind, source, detail)

OWN_KIND, OWN_SOURCE = "telemetry", "mqtt"


class TelemetryObserver:
    def __init__(
        self,
        settings: MqttSettings,
        outbox: Outbox,
        *,
        campaign: str,
        run_file: str,
        total: int,
        notify: Callable[[], None] = lambda: None,
    ) -> None:
        self.s, self.outbox, self.notify = settings, outbox, notify
        self.campaign, self.run_file, self.total = campaign, run_file, total
        self.state = ""
        self.done = 0
        self._record: Record | None = None
        self._recording = False
        self._notes: list[str] = []
        self._started_wall: float | None = None
        self._done_before: int | None = None

    # -- RunObserver -----------------------------------------------------------------------------
    def attach(self, record: Record) -> None:
        """The runtime's `event(kind, source, detail)`, for what the telemetry records itself."""
        self._record = record

    def on_event(self, event: Mapping[str, Any]) -> None:
        if event["kind"] == OWN_KIND and event["source"] == OWN_SOURCE:
            return  # in the run file; the progress messages carry the drop count
        kind = event["kind"]
        if kind == "start":
            self._started_wall = time.monotonic()
            self.set_state("running")
        elif kind == "pause":
            self.set_state("paused", reason=f"{event['source']}: {event['detail']}")
        elif kind == "resume" and self.state == "paused":
            self.set_state("running")
        topic = "fault" if payloads.is_fault(event) else "event"
        self._put(topic, payloads.event(event))
        self._record_notes()

    def on_posture(self, row: Mapping[str, Any], progress: Any) -> None:
        self.done = progress.done
        self.total = max(self.total, progress.total)
        if self._done_before is None:
            self._done_before = progress.done - 1
        n = progress.done - self._done_before
        left = max(self.total - progress.done, 0)
        t_clock = float(row["t_clock"])
        eta_clock = (t_clock - progress.started_clock) / n * left
        eta_wall = math.nan
        if self._started_wall is not None:
            eta_wall = (time.monotonic() - self._started_wall) / n * left
        self._put("posture", payloads.posture(row, progress.done))
        doc = payloads.progress(
            progress,
            t_clock=t_clock,
            t_host=float(row["t_host"]),
            eta_s=eta_wall,
            eta_clock_s=eta_clock,
            dropped=self.outbox.dropped,
        )
        self._put("progress", doc)
        self._record_notes()

    # -- what the command tells ------------------------------------------------------------------
    def set_state(self, name: str, *, reason: str = "", exit_status: int | None = None) -> None:
        """Publish the run's state (retained) if it changed."""
        if name == self.state and not reason:
            return
        self.state = name
        doc = payloads.state(
            name,
            campaign=self.campaign,
            run_file=self.run_file,
            done=self.done,
            total=self.total,
            t_host=time.time(),
            reason=reason,
            exit_status=exit_status,
        )
        self._put("state", doc, retain=True)

    def will(self) -> tuple[str, bytes]:
        """The broker's message should this process vanish: state `lost`, retained."""
        doc = payloads.state(
            "lost",
            campaign=self.campaign,
            run_file=self.run_file,
            done=self.done,
            total=self.total,
            t_host=time.time(),
            reason="the broker lost the connection to daq run without a goodbye",
        )
        return self.s.topic("state"), payloads.encode(doc)

    def clear_result(self) -> None:
        """Remove a previous run's retained result (an empty retained message deletes it)."""
        self.outbox.put(self.s.topic("result"), b"", retain=True)
        self.notify()

    def result(self, summary: Mapping[str, Any], calibration: str) -> None:
        """Table I of the identification at the end (retained)."""
        self._put("result", payloads.result(summary, calibration, self.run_file), retain=True)

    def note(self, detail: str) -> None:
        """Something to record in the run (as a `telemetry` event) at the next chance."""
        self._notes.append(detail)

    # -- plumbing ------------------------------------------------------------------------------
    def _put(self, name: str, doc: Mapping[str, Any], *, retain: bool = False) -> None:
        self.outbox.put(self.s.topic(name), payloads.encode(doc), retain=retain)
        self.notify()

    def _record_notes(self) -> None:
        """Record the drops and notes since the last time, unless inside a recording."""
        if self._record is None or self._recording:
            return
        dropped = self.outbox.take_dropped()
        notes, self._notes = self._notes, []
        if dropped:
            notes.append(
                f"{dropped} messages dropped (queue of {self.outbox.size} full), "
                f"{self.outbox.dropped} in all"
            )
        self._recording = True
        try:
            for detail in notes:
                self._record(OWN_KIND, OWN_SOURCE, detail)
        finally:
            self._recording = False
