"""A hub that speaks the socketcand protocol on 127.0.0.1: CAN across processes without a kernel
vcan module. python-can's `socketcand` interface connects to it unchanged, as it would to a real
socketcand daemon bridging a real bus.

Protocol (raw mode only): the hub greets `< hi >`; the client sends `< open CHANNEL >` and
`< rawmode >`, each answered `< ok >` on its own; then the hub sends `< frame ID SECS.USECS HEX >`
for every frame on the bus, and the client sends `< send ID LEN B0 B1 ... >`. Every frame, from
the local rig or from a client, reaches every other participant, as on a bus.

Not implemented: broadcast-manager and control modes, error frames, CAN FD, the discovery beacon.
A client that cannot keep up (over 8 MiB queued) is disconnected and logged, not waited for.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import time
from collections.abc import Sequence

import can

log = logging.getLogger(__name__)

MAX_BUFFER = 8 * 2**20


def encode_frame(msg: can.Message, t_host: float) -> bytes:
    ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    secs = int(t_host)
    usecs = int((t_host - secs) * 1e6)
    return f"< frame {ident} {secs}.{usecs:06d} {bytes(msg.data).hex().upper()} >".encode("ascii")


def parse_send(token: str) -> can.Message:
    """A `< send ID LEN B0 ... >` command as a message; raises ValueError otherwise."""
    parts = token[1:-1].split()
    if len(parts) < 3 or parts[0] != "send":
        raise ValueError(f"not a send command: {token!r}")
    ident, length = parts[1], int(parts[2], 16)
    data = bytes(int(b, 16) for b in parts[3 : 3 + length])
    if len(data) != length:
        raise ValueError(f"send command with {len(data)} of {length} bytes: {token!r}")
    return can.Message(arbitration_id=int(ident, 16), data=data, is_extended_id=len(ident) > 3)


class _Client:
    def __init__(
        self, hub: SocketcandHub, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        self.hub, self.reader, self.writer = hub, reader, writer
        self.peer = writer.get_extra_info("peername")
        self.raw = False

    def push(self, data: bytes) -> None:
        transport = self.writer.transport
        if transport.is_closing():
            return
        if transport.get_write_buffer_size() > MAX_BUFFER:
            log.error("socketcand client %s cannot keep up: disconnected", self.peer)
            transport.abort()
            return
        self.writer.write(data)

    async def serve(self) -> None:
        sock = self.writer.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.writer.write(b"< hi >")
        await self.writer.drain()
        buf = ""
        try:
            while True:
                chunk = await self.reader.read(65536)
                if not chunk:
                    return
                buf += chunk.decode("ascii", errors="replace")
                while True:
                    start = buf.find("<")
                    end = buf.find(">", start + 1)
                    if start < 0 or end < 0:
                        if start < 0:
                            buf = ""
                        break
                    token, buf = buf[start : end + 1], buf[end + 1 :]
                    await self.command(token)
        except (ConnectionError, asyncio.IncompleteReadError):
            return
        finally:
            self.hub.clients.discard(self)
            with contextlib.suppress(Exception):
                self.writer.close()

    async def command(self, token: str) -> None:
        words = token[1:-1].split()
        if not words:
            return
        if words[0] == "open":
            self.channel = words[1] if len(words) > 1 else ""
            self.writer.write(b"< ok >")
            await self.writer.drain()
        elif words[0] == "rawmode":
            self.writer.write(b"< ok >")
            await self.writer.drain()
            await asyncio.sleep(0.02)  # the client reads each reply with its own recv
            self.raw = True
            self.hub.clients.add(self)
        elif words[0] == "send" and self.raw:
            try:
                msg = parse_send(token)
            except ValueError as exc:
                log.warning("socketcand client %s: %s", self.peer, exc)
                self.writer.write(b"< error malformed send >")
                return
            self.hub.from_client(msg, self)
        else:
            self.writer.write(b"< error unsupported >")


class SocketcandHub:
    """The hub; also the simulated rig's FramePort (`send_many`, `subscribe`)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self.host, self.port = host, port
        self.clients: set[_Client] = set()
        self._server: asyncio.base_events.Server | None = None
        self._handlers: dict[int, list[object]] = {}
        self._all: list[object] = []
        self.frames_out = 0
        self.frames_in = 0

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._accept, self.host, self.port)
        self.port = self._server.sockets[0].getsockname()[1]
        log.info("socketcand hub on %s:%d", self.host, self.port)

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """One client's connection. Cancelled (the loop ends while a client is connected, or in
        its handshake), it closes and returns: Python 3.11's server callback calls
        `task.exception()` on the handler's task, which raises for a cancelled task and was
        logged as an "Exception in callback" error on every Ctrl-C at such a moment."""
        try:
            await _Client(self, reader, writer).serve()
        except asyncio.CancelledError:
            writer.close()

    def subscribe(self, ids: list[int] | None, handler: object) -> None:
        if ids is None:
            self._all.append(handler)
        else:
            for i in ids:
                self._handlers.setdefault(int(i), []).append(handler)

    def send_many(self, msgs: Sequence[can.Message], exclude: _Client | None = None) -> None:
        """Frames onto the bus: to every raw-mode client (one write per client). Each frame
        carries its own timestamp (the rig's tick, as a socketcand daemon sends the kernel's
        receive time), or the time of sending when it has none."""
        if not msgs or not self.clients:
            return
        t = time.time()
        data = b"".join(encode_frame(m, m.timestamp or t) for m in msgs)
        for c in list(self.clients):
            if c is not exclude:
                c.push(data)
        self.frames_out += len(msgs)

    def from_client(self, msg: can.Message, client: _Client) -> None:
        self.frames_in += 1
        t_host = time.time()
        for h in [*self._handlers.get(msg.arbitration_id, ()), *self._all]:
            h.on_frame(msg, t_host, t_host)  # type: ignore[attr-defined]
        self.send_many([msg], exclude=client)

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            for c in list(self.clients):
                c.writer.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 2.0)
