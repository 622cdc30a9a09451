"""The connection to the MQTT broker: one asyncio task that connects, publishes the outbox in
order, receives remote commands, and reconnects with backoff when the broker goes away.

Nothing here blocks the caller: `MqttLink.start` creates the task and returns, messages are put
in the `Outbox` (which drops, never waits), and every wait for the broker is bounded in real time
(`daq.telemetry.walltime`, correct on the stepped clock too): a connection attempt by `timeout`
(plus 1 s for the MQTT handshake), a publication's acknowledgement by `timeout`. A failed
attempt, a lost connection or a publication not acknowledged in time closes the connection and
retries after 0.5 s, then 1, 2, 4... up to 15 s (reset by a connection); the message that was on
its way is sent again. The first failure of an outage is one warning; the rest are debug lines
until a connection is made again.

aiomqtt's own parts that run elsewhere: it resolves the host and opens the TCP (and TLS)
connection in a thread of the loop's default executor (paho's blocking connect, bounded by
`timeout`; a name lookup is not), one attempt at a time; everything else runs in the loop.
Remote commands (`commands = true`): `pause`, `resume`, `abort` on `<prefix>/cmd`, as the
payload's text or as JSON `{"command": "pause"}`; a retained command (one left on the broker
before this run) and anything else are ignored and logged.

Not done here: what is published (daq.telemetry.observer), holding the stepped loop to real time
when the rig is gone (`stop` does that itself).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections.abc import Callable
from typing import Any

import aiomqtt

from daq.telemetry import walltime
from daq.telemetry.config import MqttSettings
from daq.telemetry.outbox import Outbox
from drivers.stepped import holding

log = logging.getLogger("daq.telemetry")
mqtt_log = logging.getLogger("daq.telemetry.mqtt")  # aiomqtt's and paho's own lines

BACKOFF_FIRST = 0.5  # s of real time before the first retry
BACKOFF_MAX = 15.0
HANDSHAKE = 1.0  # s beyond `timeout` for the CONNECT/CONNACK exchange
COMMANDS = ("pause", "resume", "abort")


class MqttLink:
    """The task that keeps `outbox` flowing to the broker of `settings`.

    `will`: (topic, payload) the broker publishes, retained, should the connection drop without a
    goodbye. `on_command(word)`: called in the loop for each accepted remote command.
    `persist = False`: a failed connection attempt or a lost connection ends the task instead of
    being retried (the last flush of a run that is over: one attempt).
    """

    def __init__(
        self,
        settings: MqttSettings,
        outbox: Outbox,
        *,
        will: tuple[str, bytes] | None = None,
        on_command: Callable[[str], None] | None = None,
    ) -> None:
        self.s, self.outbox, self.will, self.on_command = settings, outbox, will, on_command
        self.persist = True
        self.connected = False
        self.connections = 0  # connections made
        self.last_connected: float | None = None  # time.monotonic() of the latest
        self._task: asyncio.Task[None] | None = None
        self._wake: asyncio.Event | None = None
        self._warned = False
        self._ignored_retained = False

    # -- the caller's side ---------------------------------------------------------------------
    def start(self) -> None:
        """Start the task in the running loop (again, after `stop`, in another loop)."""
        self._wake = asyncio.Event()
        self._task = asyncio.create_task(self._run(), name="mqtt-telemetry")
        self._task.add_done_callback(_ended)

    def notify(self) -> None:
        """Something was put in the outbox."""
        if self._wake is not None:
            self._wake.set()

    async def stop(self, flush_s: float, *, connect: bool = False) -> None:
        """Let the outbox empty for at most `flush_s` s of real time while connected (or, with
        `connect`, while the task tries to connect too), then disconnect and end the task; what
        is left stays in the outbox. The stepped loop is held to real time meanwhile (the rig is
        gone, nothing else runs)."""
        task = self._task
        if task is None:
            return
        with holding(asyncio.get_running_loop()):
            deadline = time.monotonic() + flush_s
            while (
                len(self.outbox)
                and not task.done()
                and (connect or self.connected)
                and time.monotonic() < deadline
            ):
                await asyncio.sleep(0.01)
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):  # told by _ended
                await task
        self._task = self._wake = None

    # -- the task ------------------------------------------------------------------------------
    async def _run(self) -> None:
        backoff = BACKOFF_FIRST
        while True:
            client = None
            try:
                client = self._client()
                await walltime.within(client.__aenter__(), self.s.timeout + HANDSHAKE)
            except asyncio.CancelledError:
                if client is not None:
                    _release(client)
                raise
            except Exception as exc:
                if client is not None:
                    _release(client)
                self._trouble("cannot connect to", exc)
                if not self.persist:
                    return
                await walltime.sleep(backoff)
                backoff = min(2 * backoff, BACKOFF_MAX)
                continue
            self._connected()
            backoff = BACKOFF_FIRST
            try:
                await self._session(client)
            except Exception as exc:
                self._trouble("lost the connection to", exc)
            finally:
                self.connected = False
                await _close(client)
            if not self.persist:
                return
            await walltime.sleep(backoff)

    def _client(self) -> aiomqtt.Client:
        s = self.s
        will = None
        if self.will is not None:
            will = aiomqtt.Will(self.will[0], self.will[1], qos=s.qos, retain=True)
        client = aiomqtt.Client(
            s.host,
            s.port,
            username=s.user,
            password=s.password,
            logger=mqtt_log,
            will=will,
            timeout=math.inf,  # every wait is bounded here, in real time
            keepalive=s.keepalive,
            tls_context=s.tls,
            max_queued_incoming_messages=100,
        )
        _paho(client).connect_timeout = s.timeout
        return client

    def _connected(self) -> None:
        self.connected = True
        self.connections += 1
        self.last_connected = time.monotonic()
        if self._warned:
            log.warning("telemetry: connected to the MQTT broker at %s again", self.s.where)
        else:
            log.info("telemetry: connected to the MQTT broker at %s", self.s.where)
        self._warned = False
        self.outbox.connected()

    def _trouble(self, what: str, exc: BaseException) -> None:
        why = _why(exc)
        if self._warned:
            log.debug("telemetry: %s the MQTT broker at %s: %s", what, self.s.where, why)
            return
        self._warned = True
        then = (
            "the run goes on, retrying in the background"
            if self.persist
            else "the last messages are not published"
        )
        log.warning("telemetry: %s the MQTT broker at %s: %s; %s", what, self.s.where, why, then)

    async def _session(self, client: aiomqtt.Client) -> None:
        receiver = asyncio.create_task(self._receive(client), name="mqtt-telemetry-receive")
        receiver.add_done_callback(lambda _: self.notify())
        wake = self._wake
        assert wake is not None
        try:
            while True:
                if receiver.done():
                    receiver.result()  # its error ends the session
                    raise aiomqtt.MqttError("the receiving side ended")
                m = self.outbox.next()
                if m is None:
                    wake.clear()
                    if self.outbox.next() is None and not receiver.done():
                        await wake.wait()
                    continue
                self.outbox.inflight = m
                try:
                    publish = client.publish(
                        m.topic, m.payload, qos=self.s.qos, retain=m.retain, timeout=math.inf
                    )
                    await walltime.within(publish, self.s.timeout)
                finally:
                    self.outbox.inflight = None
                self.outbox.sent(m)
        finally:
            receiver.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await receiver

    async def _receive(self, client: aiomqtt.Client) -> None:
        """Commands, when enabled; either way, the end of the connection (the iterator raises)."""
        if self.s.commands:
            subscribe = client.subscribe(self.s.topic("cmd"), qos=self.s.qos, timeout=math.inf)
            await walltime.within(subscribe, self.s.timeout)
        async for message in client.messages:
            self._command(message)

    def _command(self, message: Any) -> None:
        if not self.s.commands or self.on_command is None:
            return
        if message.retain:
            if not self._ignored_retained:
                log.warning("telemetry: ignored a retained command on %s", message.topic)
                self._ignored_retained = True
            return
        word = parse_command(message.payload)
        if word is None:
            shown = bytes(message.payload or b"")[:40]
            log.warning("telemetry: ignored a command that is none of %s: %r", COMMANDS, shown)
            return
        log.info("telemetry: remote command %s", word)
        self.on_command(word)


def _ended(task: asyncio.Task[None]) -> None:
    """A task that ends otherwise than cancelled or done is a bug: told, never the run's end."""
    if task.cancelled():
        return
    exc = task.exception()
    if exc is not None:
        log.error("telemetry: the MQTT task failed; nothing more is published", exc_info=exc)


def parse_command(payload: Any) -> str | None:
    """`pause`, `resume` or `abort` from a payload (the word, or JSON {"command": word}), or
    None."""
    if not isinstance(payload, bytes | bytearray):
        return None
    try:
        text = bytes(payload).decode("utf-8").strip()
    except UnicodeDecodeError:
        return None
    if text.startswith("{"):
        try:
            doc = json.loads(text)
        except ValueError:
            return None
        text = doc.get("command") if isinstance(doc, dict) else None
        if not isinstance(text, str):
            return None
    word = text.strip().lower()
    return word if word in COMMANDS else None


def _why(exc: BaseException) -> str:
    if isinstance(exc, TimeoutError):
        return "no answer in time"
    return str(exc) or type(exc).__name__


def _paho(client: aiomqtt.Client) -> Any:
    """aiomqtt's paho client (aiomqtt < 3 keeps it there, with no public accessor)."""
    return client._client


def _release(client: aiomqtt.Client) -> None:
    """Close whatever a client still holds: its socket (which unregisters it from the loop and
    ends aiomqtt's keepalive task) and paho's wake-up socket pair. aiomqtt leaves these open
    after a failed or cancelled connection attempt."""
    with contextlib.suppress(Exception):
        _paho(client)._reset_sockets()


async def _close(client: aiomqtt.Client) -> None:
    """Say goodbye if the broker still listens (bounded), then release the client."""
    with contextlib.suppress(Exception):
        await walltime.within(client.__aexit__(None, None, None), 1.0)
    _release(client)
