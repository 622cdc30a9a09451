"""A CAN bus for asyncio drivers, built from python-can configuration.

`CanTransport(name, {"interface": "socketcand", "host": "127.0.0.1", "port": P, "channel": "can0"})`
opens any python-can bus (virtual, socketcand, socketcan, slcan, ...). Received frames are
dispatched by arbitration id to handlers registered by drivers, in the event loop's thread.

Opening is bounded (`drivers.connect`): a deadline in clock time for the whole open, a counted
number of attempts with growing pauses, one warning per retry, `ConnectError` naming the
transport and its endpoint at the end, and cancellation answered at once. For socketcand the
server's `< hi >` is first awaited on a socket of our own with a timeout; python-can's client is
created only after that, in a named thread that is abandoned if it does not return in time.
python-can's own "Failed to connect" and "Got incomplete message" warnings are dropped (the first
floods hundreds of thousands of lines while it spins, the second fires at every 1024-byte read
that splits a frame).

python-can's buses have blocking `recv`; neither the virtual nor the socketcand bus offers a file
descriptor for the event loop. On the stepped clock (`drivers.stepped`) a virtual bus is polled
by the loop before time moves on, with no thread. Otherwise each transport runs one explicit,
named reader thread that does
nothing but `bus.recv` and hand the frames it finds waiting, in batches, to the loop, or, after
LISTEN seconds without any, say that the bus was quiet until then (`heard`): silence that the
reader did not hear - because it was not scheduled - is not counted against a device. A failure
of that thread is not silent: it is delivered to the loop, logged, and reported to every
handler's `on_transport_down`. What is not detected here: a socketcand server that died while the
client keeps spinning (its recv returns nothing) - the drivers see that as silence and report
their channels stale.

Frame timestamps: a sent frame that carries none is stamped with the host's wall time, and a
virtual bus keeps the sender's stamps (`preserve_timestamps`), as real interfaces stamp frames at
their source. `source_time` turns a received frame's stamp into clock time. Every frame's source
time is also evidence for the drivers on the bus: a channel silent for longer than its limit
while the bus carries later frames is stale (`DriverBase.evidence`).
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Iterable
from typing import Any, Protocol

import can

from drivers.clock import Clock, wall_map
from drivers.connect import (
    ConnectError,
    PermanentError,
    RetryPolicy,
    TransportError,
    call_in_thread,
    open_with_retries,
    socketcand_greeting,
)
from drivers.stepped import SteppedLoop, stepped_loop
from drivers.tap import RawRecord, Taps
from drivers.transport import Subscribers, TransportHealth

__all__ = ["CanTransport", "ConnectError", "FrameHandler", "TransportError", "source_time"]

log = logging.getLogger(__name__)

BATCH = 512  # frames handed to the loop in one call at most
LISTEN = 0.002  # wall seconds the reader waits for a frame before saying the bus is quiet
MAX_STAMP_AGE = 60.0  # wall seconds: an older (or much newer) frame stamp is not believed


class _SocketcandNoise(logging.Filter):
    """Drops python-can socketcand warnings that repeat without limit and say nothing new."""

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        return not text.startswith(("Got incomplete message", "Failed to connect to server"))


_SOCKETCAND_LOG = logging.getLogger("can.interfaces.socketcand.socketcand")
_FILTER = _SocketcandNoise()


def source_time(msg: can.Message, clock: Clock) -> float | None:
    """The clock time at which a received frame was stamped at its source (None when it carries
    no believable stamp: none, or one more than a minute off the host's wall clock)."""
    stamp = msg.timestamp
    wm = wall_map(clock)
    if not stamp or not -1.0 < wm.age(stamp) < MAX_STAMP_AGE:
        return None
    return wm.clock_of(stamp)


def endpoint(config: dict[str, Any]) -> str:
    """Where a bus configuration points, in the rig file's terms."""
    interface = config.get("interface", "?")
    channel = config.get("channel", "")
    if interface == "socketcand":
        return f"socketcand at {config.get('host')}:{config.get('port')} (channel {channel})"
    if interface == "socketcan":
        return f"SocketCAN interface {channel}"
    if interface == "virtual":
        return f"virtual bus {channel}"
    return f"{interface} bus {channel}".rstrip()


class FrameHandler(Protocol):
    """What a driver implements to receive frames."""

    def on_frame(self, msg: can.Message, t_clock: float, t_host: float) -> None: ...

    def on_transport_down(self, detail: str, t_clock: float, t_host: float) -> None: ...


def frame_record(
    transport: str, direction: str, msg: can.Message, t_host: float, t_clock: float
) -> RawRecord:
    """The raw record of one frame, with its own stamp (the source's wall time)."""
    return RawRecord(
        transport,
        "can",
        direction,  # type: ignore[arg-type]
        t_host,
        t_clock,
        bytes(msg.data),
        msg.arbitration_id,
        stamp=float(msg.timestamp or 0.0),
        extended=bool(msg.is_extended_id),
    )


def deliver(
    subscribers: Subscribers,
    taps: Taps,
    name: str,
    clock: Clock,
    batch: Iterable[can.Message],
    t_clock: float,
    t_host: float,
) -> None:
    """Hand received frames to their taps and subscribers, and their source times to the
    watchers as evidence (shared by every CAN transport, live or replayed)."""
    for msg in batch:
        if taps:
            taps.emit(frame_record(name, "rx", msg, t_host, t_clock))
        for h in subscribers.of(msg.arbitration_id):
            h.on_frame(msg, t_clock, t_host)
        t_source = source_time(msg, clock)
        subscribers.evidence(t_clock if t_source is None else t_source, t_clock, t_host)


class CanTransport:
    """One python-can bus shared by the drivers of the devices on it (a `drivers.transport`
    Transport)."""

    kind = "can"

    def __init__(
        self,
        name: str,
        config: dict[str, Any],
        clock: Clock,
        policy: RetryPolicy | None = None,
    ) -> None:
        self.name = name
        self.config = dict(config)
        if self.config.get("interface") == "virtual":
            self.config.setdefault("preserve_timestamps", True)
        self.clock = clock
        self.policy = policy or RetryPolicy()
        self.taps = Taps(name)
        self.bus: can.BusABC | None = None
        self.subscribers = Subscribers()
        self._thread: threading.Thread | None = None
        self._stepped: SteppedLoop | None = None  # polled by a stepped loop instead of a thread
        self._stop = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self.frames_rx = 0
        self.frames_tx = 0
        self.last_rx: float | None = None  # clock time of the last frame handed to the drivers
        self.heard: float | None = None  # clock time until which the bus had nothing more
        self.error: str | None = None

    @property
    def what(self) -> str:
        return f"CAN transport {self.name!r}"

    def subscribe(self, ids: Iterable[int] | None, handler: FrameHandler) -> None:
        """Deliver frames with these arbitration ids (None: every frame) to handler."""
        self.subscribers.add(ids, handler)

    def health(self) -> TransportHealth:
        return {
            "kind": "can",
            "endpoint": endpoint(self.config),
            "connected": self.bus is not None and self.error is None,
            "rx": self.frames_rx,
            "tx": self.frames_tx,
            "last_rx": self.last_rx,
            "error": self.error,
        }

    async def _attempt(self, remaining: float) -> can.BusABC:
        """One try at opening the bus within `remaining` clock seconds."""
        wall = remaining / self.clock.speed
        loop = asyncio.get_running_loop()
        start = loop.time()
        if self.config.get("interface") == "socketcand":
            host, port = self.config.get("host"), self.config.get("port")
            if not isinstance(host, str) or not isinstance(port, int):
                raise PermanentError("socketcand needs a host (string) and a port (integer)")
            await socketcand_greeting(host, port, wall)

        def create() -> can.BusABC:
            return can.Bus(**self.config)

        if self.config.get("interface") == "virtual" and stepped_loop(loop) is not None:
            # an in-process bus opens at once; made here, no thread moves the stepped clock
            return create()

        def discard(bus: can.BusABC) -> None:
            bus.shutdown()

        try:
            return await call_in_thread(
                create,
                name=f"can-open:{self.name}",
                timeout=max(wall - (loop.time() - start), 0.01),
                discard=discard,
            )
        except TimeoutError:
            raise TimeoutError("python-can did not finish opening the bus in time") from None
        except (ImportError, TypeError, ValueError, NotImplementedError) as exc:
            raise PermanentError(str(exc)) from None

    async def open(self) -> None:
        """Open the bus within the retry policy and start the reader thread; raises ConnectError
        naming the transport and its endpoint when it cannot."""
        self._loop = asyncio.get_running_loop()
        if self.config.get("interface") == "socketcand" and _FILTER not in _SOCKETCAND_LOG.filters:
            _SOCKETCAND_LOG.addFilter(_FILTER)
        self.bus = await open_with_retries(
            self._attempt,
            subject=self.what,
            endpoint=endpoint(self.config),
            clock=self.clock,
            policy=self.policy,
        )
        self._stop.clear()
        stepped = stepped_loop(self._loop)
        if stepped is not None and self.config.get("interface") == "virtual":
            self._stepped = stepped
            stepped.add_poller(self._poll)
            return
        self._thread = threading.Thread(
            target=self._reader, name=f"can-rx:{self.name}", daemon=True
        )
        self._thread.start()

    def _poll(self) -> int:
        """On a stepped loop (an in-process virtual bus, no thread): hand the frames waiting on
        the bus to the loop; the bus is heard to be quiet until now. Returns how many."""
        bus = self.bus
        if bus is None:
            return 0
        batch: list[can.Message] = []
        try:
            while len(batch) < BATCH and (msg := bus.recv(timeout=0)) is not None:
                batch.append(msg)
        except Exception as exc:  # reported like the reader thread's failures
            assert self._loop is not None
            self._loop.call_soon(self._down, f"{type(exc).__name__}: {exc}")
            return 1
        now = self.clock.now()
        if not batch:
            self._quiet(now)
            return 0
        assert self._loop is not None
        self._loop.call_soon(self._dispatch, batch, time.time(), now)
        return len(batch)

    def _reader(self) -> None:
        """The reader thread: frames in batches to the loop; and, every LISTEN seconds without
        any, word that the bus was heard to be quiet until then (`heard`)."""
        assert self.bus is not None and self._loop is not None
        loop, bus, clock = self._loop, self.bus, self.clock
        try:
            while not self._stop.is_set():
                asked = time.monotonic()
                msg = bus.recv(timeout=LISTEN)
                if msg is None:
                    # a socketcand client whose server died returns at once, for ever: wait out
                    # the period so that neither this thread nor the loop spins
                    rest = LISTEN - (time.monotonic() - asked)
                    if rest > 0:
                        self._stop.wait(rest)
                    loop.call_soon_threadsafe(self._quiet, clock.now())
                    continue
                t_host = time.time()
                batch = [msg]
                while len(batch) < BATCH and (more := bus.recv(timeout=0)) is not None:
                    batch.append(more)
                loop.call_soon_threadsafe(self._dispatch, batch, t_host, clock.now())
        except Exception as exc:  # reported to the loop, never swallowed
            if not self._stop.is_set():
                try:
                    loop.call_soon_threadsafe(self._down, f"{type(exc).__name__}: {exc}")
                except RuntimeError:  # the loop is closed already
                    log.error("CAN transport %s failed after its loop closed: %s", self.name, exc)

    def _quiet(self, until: float) -> None:
        self.heard = max(self.heard or until, until)

    def _dispatch(self, batch: list[can.Message], t_host: float, until: float) -> None:
        """Hand a batch to the handlers; the reader had nothing more at clock time `until`."""
        t_clock = self.clock.now()
        self.frames_rx += len(batch)
        self.last_rx = t_clock
        deliver(self.subscribers, self.taps, self.name, self.clock, batch, t_clock, t_host)
        self._quiet(max(until, t_clock))

    def _down(self, detail: str) -> None:
        self.error = detail
        log.error("CAN transport %s failed: %s", self.name, detail)
        t_clock, t_host = self.clock.now(), time.time()
        for h in self.subscribers.unique():
            h.on_transport_down(detail, t_clock, t_host)

    def send(self, msg: can.Message) -> None:
        """Send one frame (stamped with the wall time if it carries no stamp); a failing bus is
        reported to the handlers and raised (TransportError)."""
        if self.bus is None:
            raise TransportError(f"{self.what}: not open")
        if not msg.timestamp:
            msg.timestamp = time.time()
        try:
            self.bus.send(msg)
        except (OSError, can.CanError) as exc:
            self._down(f"{type(exc).__name__}: {exc}")
            raise TransportError(f"{self.what}: send failed: {exc}") from None
        self.frames_tx += 1
        if self.taps:
            self.taps.emit(frame_record(self.name, "tx", msg, time.time(), self.clock.now()))

    async def close(self) -> None:
        """Stop the reader thread (waiting for it at most 2 s, without blocking the loop) and
        shut the bus down."""
        self._stop.set()
        if self._stepped is not None:
            self._stepped.remove_poller(self._poll)
            self._stepped = None
        thread, self._thread = self._thread, None
        if thread is not None:
            loop = asyncio.get_running_loop()
            deadline = loop.time() + 2.0
            while thread.is_alive() and loop.time() < deadline:
                await asyncio.sleep(0.01)
            if thread.is_alive():
                log.warning("CAN transport %s: reader thread did not stop in 2 s", self.name)
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except Exception as exc:  # a bus that fails to shut down is reported, not raised
                log.warning("CAN transport %s: shutdown failed: %s", self.name, exc)
            self.bus = None
