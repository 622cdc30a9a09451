"""Opening transports is bounded: an unreachable socketcand endpoint fails fast with a handful of
log lines, a peer that accepts and never greets is abandoned after the stated timeout, a
cancelled open returns at once, and the error names the transport and its endpoint. Network
traffic only to 127.0.0.1."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from drivers.can_transport import CanTransport
from drivers.clock import ScaledClock
from drivers.connect import ConnectError, RetryPolicy
from drivers.serial_transport import SerialTransport
from tests.conftest import ROOT


def closed_port() -> int:
    """A port on 127.0.0.1 that nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def silent_listener() -> Iterator[int]:
    """A port that accepts TCP connections (the kernel completes them) and never says a word."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(16)
        yield s.getsockname()[1]


def socketcand(port: int) -> dict:
    return {"interface": "socketcand", "host": "127.0.0.1", "port": port, "channel": "can0"}


async def test_unreachable_endpoint_fails_fast_with_few_log_lines(caplog) -> None:
    port = closed_port()
    policy = RetryPolicy(timeout=3.0, attempts=4, backoff=0.1)
    t = CanTransport("can", socketcand(port), ScaledClock(), policy)
    t0 = time.monotonic()
    with caplog.at_level(logging.DEBUG), pytest.raises(ConnectError) as info:
        await t.open()
    spent = time.monotonic() - t0
    assert spent < 1.0  # 4 refused attempts and 0.1 + 0.2 + 0.4 s of pauses
    text = str(info.value)
    assert f"socketcand at 127.0.0.1:{port}" in text and "connection refused" in text
    assert "4 attempts" in text and "CAN transport 'can'" in text
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 3, [r.getMessage() for r in warnings]  # one a retry
    assert len(caplog.records) <= 6, [r.getMessage() for r in caplog.records]
    assert all("attempt" in r.getMessage() for r in warnings)


async def test_silent_peer_is_abandoned_after_the_timeout() -> None:
    with silent_listener() as port:
        policy = RetryPolicy(timeout=1.0, attempts=3, backoff=0.1)
        t = CanTransport("can", socketcand(port), ScaledClock(), policy)
        t0 = time.monotonic()
        with pytest.raises(ConnectError) as info:
            await t.open()
        spent = time.monotonic() - t0
    assert 1.0 <= spent < 1.3, spent
    assert "no socketcand greeting" in str(info.value)


async def test_timeout_is_in_clock_time() -> None:
    """At clock speed 4, a 2 s (clock) timeout is half a second of wall time."""
    with silent_listener() as port:
        t = CanTransport("can", socketcand(port), ScaledClock(4.0), RetryPolicy(timeout=2.0))
        t0 = time.monotonic()
        with pytest.raises(ConnectError):
            await t.open()
    assert 0.5 <= time.monotonic() - t0 < 0.8


async def test_cancelled_open_returns_at_once() -> None:
    with silent_listener() as port:
        t = CanTransport("can", socketcand(port), ScaledClock(), RetryPolicy(timeout=30.0))
        task = asyncio.get_running_loop().create_task(t.open())
        await asyncio.sleep(0.2)
        t0 = time.monotonic()
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        assert time.monotonic() - t0 < 0.05


async def test_a_peer_that_speaks_something_else_is_refused_at_once() -> None:
    async def http(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        writer.write(b"HTTP/1.1 400 Bad Request>\r\n")
        await writer.drain()
        writer.close()

    server = await asyncio.start_server(http, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    try:
        t = CanTransport("can", socketcand(port), ScaledClock(), RetryPolicy(attempts=4))
        t0 = time.monotonic()
        with pytest.raises(ConnectError, match="not a socketcand greeting"):
            await t.open()
        assert time.monotonic() - t0 < 0.5  # no retries for a misconfiguration
    finally:
        server.close()


async def test_an_unknown_interface_is_refused_at_once() -> None:
    t = CanTransport("can", {"interface": "no-such-interface", "channel": "x"}, ScaledClock())
    with pytest.raises(ConnectError, match="no-such-interface bus x"):
        await t.open()


async def test_serial_port_that_never_appears(tmp_path: Path) -> None:
    port = tmp_path / "ttyUSB9"
    policy = RetryPolicy(timeout=0.5, attempts=10, backoff=0.1)
    t = SerialTransport("lvdt", str(port), ScaledClock(), policy=policy)
    t0 = time.monotonic()
    with pytest.raises(ConnectError) as info:
        await t.open()
    assert 0.5 <= time.monotonic() - t0 < 0.8  # attempts until the deadline
    assert f"serial port {port}" in str(info.value) and "does not exist" in str(info.value)


@pytest.mark.parametrize("kind", ["regular file", "fifo", "directory"])
async def test_serial_port_that_is_not_a_device(tmp_path: Path, kind: str) -> None:
    port = tmp_path / "port"
    if kind == "regular file":
        port.write_text("")
    elif kind == "fifo":
        os.mkfifo(port)
    else:
        port.mkdir()
    t = SerialTransport("lvdt", str(port), ScaledClock(), policy=RetryPolicy(attempts=5))
    t0 = time.monotonic()
    with pytest.raises(ConnectError, match="not a serial device"):
        await t.open()
    assert time.monotonic() - t0 < 0.2


def hardware_rig(tmp_path: Path, port: int) -> Path:
    """The example rig as hardware, its socketcand daemon at 127.0.0.1:port."""
    text = (
        (ROOT / "examples" / "rig.toml")
        .read_text()
        .replace('backend = "sim"', 'backend = "hardware"')
        .replace("port = 29536", f"port = {port}")
        .replace(
            'geometry = "hexaslide.toml"', f'geometry = "{ROOT / "examples" / "hexaslide.toml"}"'
        )
    )
    p = tmp_path / "rig.toml"
    p.write_text(text)
    return p


@pytest.mark.slow
def test_probe_of_an_unreachable_rig_ends_in_seconds(tmp_path: Path) -> None:
    """`daq probe` of a rig whose socketcand daemon is not running: exit 2, the retries'
    warnings and one error line naming the rig file, the transport and the endpoint. Its time
    beyond that of a probe that fails before connecting (Python's start and the imports, which
    a loaded host stretches) is the default policy's 4 attempts and 1.4 s of pauses."""

    def probe(path: Path) -> tuple[subprocess.CompletedProcess[str], float]:
        t0 = time.monotonic()
        r = subprocess.run(
            [sys.executable, "-m", "daq.cli", "probe", str(path)],
            capture_output=True,
            text=True,
            timeout=60,
        )
        return r, time.monotonic() - t0

    _, start_up = probe(tmp_path / "missing.toml")
    port = closed_port()
    rig = hardware_rig(tmp_path, port)
    r, spent = probe(rig)
    assert r.returncode == 2, r.stderr
    assert spent - start_up < 2.5, (spent, start_up)
    assert spent < 5.0 or start_up > 2.5, (spent, start_up)
    lines = r.stderr.strip().splitlines()
    assert 1 <= len(lines) <= 5, lines  # at most one warning a retry, then the error
    last = lines[-1]
    assert str(rig) in last and "transports.can" in last, last
    assert f"socketcand at 127.0.0.1:{port}" in last and "connection refused" in last, last
    assert "Traceback" not in r.stderr


@pytest.mark.slow
def test_sigint_while_connecting_to_a_silent_peer(tmp_path: Path) -> None:
    """SIGINT during the wait for a greeting that never comes ends the command within 1 s."""
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(4)
        server.settimeout(60)
        rig = hardware_rig(tmp_path, server.getsockname()[1])
        child = subprocess.Popen(
            [sys.executable, "-m", "daq.cli", "probe", str(rig)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            peer, _ = server.accept()  # the command is connected, waiting for `< hi >`
            time.sleep(0.2)
            assert child.poll() is None, child.stderr.read() if child.stderr else ""
            t0 = time.monotonic()
            child.send_signal(signal.SIGINT)
            rc = child.wait(5)
            spent = time.monotonic() - t0
            peer.close()
        finally:
            if child.poll() is None:
                child.kill()
    assert spent < 1.0, spent
    assert rc == 130, (rc, child.stderr.read() if child.stderr else "")
