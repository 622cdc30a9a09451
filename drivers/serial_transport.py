"""A serial line for asyncio drivers, built from pyserial: a pty, /dev/ttyUSB0, or any port URL.

Reads are driven by the event loop (the port's file descriptor, no thread). When the peer goes
away (EOF on a pty, EIO, a USB adapter pulled out) the transport reports it to its handler,
closes, and tries to open the port again every `reconnect_period` clock seconds; the path is
looked up afresh each time, so a simulator that publishes its pty through a symlink can come back
on another pty. pyserial discards bytes that arrived before the port was opened.

The first open is bounded like every transport's (`drivers.connect`): a deadline in clock time,
counted attempts with growing pauses (a USB adapter that is still being enumerated), one warning
per retry, then `ConnectError` naming the transport and the port. A path that exists but is not
a character device (a regular file, a FIFO, a directory) is refused at once, before any open.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import stat
import time
from collections.abc import Iterable
from typing import Protocol

import serial

from drivers.clock import Clock
from drivers.connect import PermanentError, RetryPolicy, open_with_retries
from drivers.tap import RawRecord, Taps
from drivers.transport import Subscribers, TransportHealth

log = logging.getLogger(__name__)


class ByteHandler(Protocol):
    def on_bytes(self, data: bytes, t_clock: float, t_host: float) -> None: ...

    def on_transport_down(self, detail: str, t_clock: float, t_host: float) -> None: ...

    def on_transport_up(self, t_clock: float, t_host: float) -> None: ...


class SerialTransport:
    """One serial port, read by the event loop, reconnecting after failures (a
    `drivers.transport` Transport: any number of subscribers get every chunk)."""

    kind = "serial"

    def __init__(
        self,
        name: str,
        port: str,
        clock: Clock,
        baudrate: int = 9600,
        reconnect_period: float = 0.5,
        policy: RetryPolicy | None = None,
    ) -> None:
        self.name = name
        self.port = port
        self.clock = clock
        self.baudrate = baudrate
        self.reconnect_period = reconnect_period
        self.policy = policy or RetryPolicy()
        self.taps = Taps(name)
        self.subscribers = Subscribers()
        self._ser: serial.Serial | None = None
        self._reconnect: asyncio.Task[None] | None = None
        self._closing = False
        self.bytes_rx = 0
        self.bytes_tx = 0
        self.error: str | None = None
        self.last_rx: float | None = None  # clock time of the last bytes handed to the driver
        self.connected = False

    def subscribe(self, ids: Iterable[int] | None, handler: ByteHandler) -> None:
        """Deliver every chunk of bytes received to handler (a serial line has no ids: None)."""
        if ids is not None:
            raise ValueError(f"serial transport {self.name!r}: a serial line has no message ids")
        self.subscribers.add(None, handler)

    def health(self) -> TransportHealth:
        return {
            "kind": "serial",
            "endpoint": f"serial port {self.port}",
            "connected": self.connected,
            "rx": self.bytes_rx,
            "tx": self.bytes_tx,
            "last_rx": self.last_rx,
            "error": self.error,
        }

    def _open_port(self) -> None:
        path = os.path.realpath(self.port) if os.path.islink(self.port) else self.port
        try:
            mode = os.stat(path).st_mode
        except FileNotFoundError:
            raise FileNotFoundError(f"{self.port} does not exist") from None
        if not stat.S_ISCHR(mode):
            raise PermanentError(f"{self.port} is not a serial device (not a character device)")
        ser = serial.Serial()
        ser.port = path
        ser.baudrate = self.baudrate
        ser.timeout = 0
        ser.open()
        ser.reset_input_buffer()  # what waited before we listened is old (and often a partial line)
        self._ser = ser
        asyncio.get_running_loop().add_reader(ser.fileno(), self._readable)
        self.connected = True

    async def _attempt(self, remaining: float) -> None:
        try:
            self._open_port()
        except serial.SerialException as exc:
            raise OSError(str(exc)) from None

    async def open(self) -> None:
        """Open the port within the retry policy; raises ConnectError naming the transport and
        the port when it cannot."""
        self._closing = False
        await open_with_retries(
            self._attempt,
            subject=f"serial transport {self.name!r}",
            endpoint=f"serial port {self.port}",
            clock=self.clock,
            policy=self.policy,
        )

    def _readable(self) -> None:
        assert self._ser is not None
        try:
            data = os.read(self._ser.fileno(), 4096)
        except OSError as exc:
            self._lost(f"{type(exc).__name__}: {exc}")
            return
        if not data:
            self._lost("end of file: the device went away")
            return
        self.bytes_rx += len(data)
        t_host, t_clock = time.time(), self.clock.now()
        self.last_rx = t_clock
        if self.taps:
            self.taps.emit(RawRecord(self.name, "serial", "rx", t_host, t_clock, data))
        for h in self.subscribers.all:
            h.on_bytes(data, t_clock, t_host)

    def send(self, data: bytes) -> None:
        """Write bytes to the port (OSError when it is not connected)."""
        if self._ser is None:
            raise OSError(f"{self.name}: not connected")
        self._ser.write(data)
        self.bytes_tx += len(data)
        if self.taps:
            self.taps.emit(
                RawRecord(self.name, "serial", "tx", time.time(), self.clock.now(), data)
            )

    def _drop(self) -> None:
        if self._ser is not None:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._ser.fileno())
            with contextlib.suppress(Exception):
                self._ser.close()
        self._ser = None
        self.connected = False

    def _lost(self, detail: str) -> None:
        self._drop()
        log.warning("serial transport %s lost: %s", self.name, detail)
        self.error = detail
        for h in self.subscribers.all:
            h.on_transport_down(detail, self.clock.now(), time.time())
        if not self._closing and (self._reconnect is None or self._reconnect.done()):
            self._reconnect = asyncio.get_running_loop().create_task(self._reconnect_loop())

    async def _reconnect_loop(self) -> None:
        while not self._closing:
            await self.clock.sleep(self.reconnect_period)
            try:
                self._open_port()
            except (OSError, serial.SerialException, PermanentError):
                continue
            log.info("serial transport %s reconnected", self.name)
            self.error = None
            for h in self.subscribers.all:
                h.on_transport_up(self.clock.now(), time.time())
            return

    async def close(self) -> None:
        self._closing = True
        if self._reconnect is not None:
            self._reconnect.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reconnect
        self._drop()
