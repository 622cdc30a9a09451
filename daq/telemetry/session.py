"""One `daq run`'s telemetry from start to end: what the command calls, in this order.

1. `Telemetry(settings, ...)`, before anything is connected;
2. `await open(control)` in the campaign's event loop: the state `running`, the previous run's
   retained result cleared, the link's task started (it connects in the background: a broker
   that is down delays nothing); `observer` goes to `execute(observers=...)`; remote commands
   act on `control` (a RunControl) and are noted in the run;
3. `ended(exc)` if the campaign raised: the state `stopped` (exit 3 or 130: data kept, the run
   resumable) or `failed` (anything else), with the exit status;
4. `await suspend()` before that loop closes: while connected, at most 2 s (or `timeout`) of
   real time to send what waits; then the connection is closed; what is left waits in the
   outbox;
5. `finish(...)` after the identification, outside any loop: the result (Table I) when there is
   one, the final state, sent in a loop of its own within `timeout` s of real time, on one
   connection attempt (not retried). A Ctrl-C meanwhile cuts it short.

Not done here: the identification itself, printing (the command does both).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Mapping
from typing import Any

from calib import InputError
from daq.boundary import CommandFaultError
from daq.run_control import RunControl
from daq.telemetry.config import MqttSettings
from daq.telemetry.link import MqttLink
from daq.telemetry.observer import TelemetryObserver
from daq.telemetry.outbox import Outbox
from drivers.connect import TransportError

log = logging.getLogger("daq.telemetry")

SUSPEND_FLUSH_S = 2.0


class Telemetry:
    def __init__(self, settings: MqttSettings, *, campaign: str, run_file: str, total: int) -> None:
        self.settings = settings
        self.outbox = Outbox(settings.queue)
        self.observer = TelemetryObserver(
            settings, self.outbox, campaign=campaign, run_file=run_file, total=total
        )
        self.link = MqttLink(
            settings, self.outbox, will=self.observer.will(), on_command=self._command
        )
        self.observer.notify = self.link.notify
        self.control: RunControl | None = None
        self._ended = False

    async def open(self, control: RunControl) -> None:
        self.control = control
        self.observer.clear_result()
        self.observer.set_state("running")
        self.link.start()

    def ended(self, exc: BaseException) -> None:
        """The campaign (or what followed it) raised `exc`: the final state says so."""
        if self._ended:
            return
        self._ended = True
        name, status, reason = _ending(exc)
        self.observer.set_state(name, reason=reason, exit_status=status)

    async def suspend(self) -> None:
        await self.link.stop(min(SUSPEND_FLUSH_S, self.settings.timeout))

    def finish(self, *, summary: Mapping[str, Any] | None = None, calibration: str = "") -> None:
        """The result (`summary` of the identification saved as `calibration`) and the state
        `complete` unless `ended` told otherwise; then the last flush."""
        if summary is not None:
            self.observer.result(summary, calibration)
        if not self._ended:
            self._ended = True
            self.observer.set_state("complete", exit_status=0)
        self.link.persist = False
        try:
            asyncio.run(self._flush())
        except (Exception, KeyboardInterrupt) as exc:
            log.debug("telemetry: the last flush was cut short: %r", exc)
        left, dropped = len(self.outbox), self.outbox.dropped
        log.info(
            "telemetry: %d messages published, %d dropped from a full queue, %d not sent",
            self.outbox.published,
            dropped,
            left,
        )

    async def _flush(self) -> None:
        self.link.start()
        await self.link.stop(self.settings.timeout, connect=True)

    def _command(self, word: str) -> None:
        control = self.control
        if control is None:
            return
        self.observer.note(f"remote command {word} received")
        if word == "pause":
            control.pause()
        elif word == "resume":
            control.resume()
        elif word == "abort":
            control.abort("remote command abort")


def _ending(exc: BaseException) -> tuple[str, int, str]:
    """The state, exit status and reason of a run that raised `exc` (as daq.boundary maps it)."""
    reason = type(exc).__name__
    with contextlib.suppress(Exception):
        reason = str(exc) or reason
    if isinstance(exc, InputError):
        return "failed", 2, reason
    if isinstance(exc, CommandFaultError | TransportError):
        return "stopped", 3, reason
    if isinstance(exc, KeyboardInterrupt | asyncio.CancelledError):
        return "stopped", 130, "interrupted"
    if isinstance(exc, OSError | MemoryError):
        return "failed", 2, reason
    return "failed", 1, f"internal error ({type(exc).__name__}: {reason})"
