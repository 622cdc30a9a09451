"""A CAN bus for asyncio drivers, built from python-can configuration.

`CanTransport(name, {"interface": "socketcand", "host": "127.0.0.1", "port": P, "channel": "can0"})`
opens any python-can bus (virtual, socketcand, socketcan, slcan, ...). Received frames are
dispatched by arbitration id to handlers registered by drivers, in the event loop's thread.

python-can's buses have blocking `recv`; neither the virtual nor the socketcand bus offers a file
descriptor for the event loop. So each transport runs one explicit, named reader thread that does
nothing but `bus.recv` and hand frames to the loop. A failure of that thread is not silent: it is
delivered to the loop, logged, and reported to every handler's `on_transport_down`. What is not
detected here: a socketcand server that died while the client keeps spinning (its recv returns
nothing) - the drivers see that as silence and report their channels stale.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections.abc import Iterable
from typing import Any, Protocol

import can

from drivers.clock import Clock
from drivers.tap import RawRecord, Taps

log = logging.getLogger(__name__)


class _IncompleteFrameFilter(logging.Filter):
    """python-can's socketcand client warns on every TCP read that splits a frame, which TCP does
    routinely at kHz rates; it then waits for the rest. Only that message is dropped."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "Got incomplete message" not in record.getMessage()


_SOCKETCAND_LOG = logging.getLogger("can.interfaces.socketcand.socketcand")
_FILTER = _IncompleteFrameFilter()


class FrameHandler(Protocol):
    """What a driver implements to receive frames."""

    def on_frame(self, msg: can.Message, t_clock: float, t_host: float) -> None: ...

    def on_transport_down(self, detail: str, t_clock: float, t_host: float) -> None: ...


class TransportError(RuntimeError):
    """A transport could not be opened or used."""


class CanTransport:
    """One python-can bus shared by the drivers of the devices on it."""

    def __init__(
        self, name: str, config: dict[str, Any], clock: Clock, open_timeout: float = 15.0
    ) -> None:
        self.name = name
        self.config = dict(config)
        self.clock = clock
        self.open_timeout = open_timeout
        self.taps = Taps(name)
        self.bus: can.BusABC | None = None
        self._handlers: dict[int, list[FrameHandler]] = {}
        self._all: list[FrameHandler] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self.frames_rx = 0
        self.frames_tx = 0
        self.error: str | None = None

    def subscribe(self, ids: Iterable[int] | None, handler: FrameHandler) -> None:
        """Deliver frames with these arbitration ids (None: every frame) to handler."""
        if ids is None:
            self._all.append(handler)
            return
        for i in ids:
            self._handlers.setdefault(int(i), []).append(handler)

    async def open(self) -> None:
        """Create the bus (in a worker, since some interfaces block while connecting) and start
        the reader thread. Raises TransportError with the interface's own message on failure."""
        self._loop = asyncio.get_running_loop()
        if self.config.get("interface") == "socketcand" and _FILTER not in _SOCKETCAND_LOG.filters:
            _SOCKETCAND_LOG.addFilter(_FILTER)
        try:
            self.bus = await asyncio.wait_for(
                asyncio.to_thread(lambda: can.Bus(**self.config)), timeout=self.open_timeout
            )
        except (TimeoutError, OSError, can.CanError, ValueError, ImportError) as exc:
            raise TransportError(f"{self.name}: cannot open CAN bus {self.config}: {exc}") from None
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._reader, name=f"can-rx:{self.name}", daemon=True
        )
        self._thread.start()

    def _reader(self) -> None:
        assert self.bus is not None and self._loop is not None
        loop, bus = self._loop, self.bus
        try:
            while not self._stop.is_set():
                msg = bus.recv(timeout=0.05)
                if msg is not None:
                    loop.call_soon_threadsafe(self._dispatch, msg, time.time())
        except Exception as exc:  # reported to the loop, never swallowed
            if not self._stop.is_set():
                with contextlib.suppress(RuntimeError):
                    loop.call_soon_threadsafe(self._down, f"{type(exc).__name__}: {exc}")

    def _dispatch(self, msg: can.Message, t_host: float) -> None:
        self.frames_rx += 1
        t_clock = self.clock.now()
        if self.taps:
            self.taps.emit(
                RawRecord(
                    self.name, "can", "rx", t_host, t_clock, bytes(msg.data), msg.arbitration_id
                )
            )
        for h in self._handlers.get(msg.arbitration_id, ()):
            h.on_frame(msg, t_clock, t_host)
        for h in self._all:
            h.on_frame(msg, t_clock, t_host)

    def _down(self, detail: str) -> None:
        self.error = detail
        log.error("CAN transport %s failed: %s", self.name, detail)
        t_clock, t_host = self.clock.now(), time.time()
        seen: set[int] = set()
        for hs in [*self._handlers.values(), self._all]:
            for h in hs:
                if id(h) not in seen:
                    seen.add(id(h))
                    h.on_transport_down(detail, t_clock, t_host)

    def send(self, msg: can.Message) -> None:
        """Send one frame; a failing bus is reported to the handlers and raised (TransportError)."""
        if self.bus is None:
            raise TransportError(f"{self.name}: not open")
        try:
            self.bus.send(msg)
        except (OSError, can.CanError) as exc:
            self._down(f"{type(exc).__name__}: {exc}")
            raise TransportError(f"{self.name}: send failed: {exc}") from None
        self.frames_tx += 1
        if self.taps:
            self.taps.emit(
                RawRecord(
                    self.name,
                    "can",
                    "tx",
                    time.time(),
                    self.clock.now(),
                    bytes(msg.data),
                    msg.arbitration_id,
                )
            )

    async def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, 2.0)
            self._thread = None
        if self.bus is not None:
            with contextlib.suppress(Exception):
                self.bus.shutdown()
            self.bus = None
