"""Connecting to a rig: transports and drivers from a rig file, with the simulated or the real
hardware behind them chosen by `backend` alone.

- `hardware`: the transports as the rig file writes them (a socketcand daemon, SocketCAN, a USB
  serial adapter...).
- `sim`: a simulated rig in this process on a python-can virtual bus and a pty.
- `sim-process`: `daq sim serve` in a child process; the endpoints file it writes names the
  socketcand hub and the pty.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import serial

from calib import InputError
from daq.rigfile import CanTransportSpec, Rig, SerialTransportSpec
from drivers.base import Driver
from drivers.can_transport import CanTransport, TransportError
from drivers.clock import Clock, ScaledClock
from drivers.registry import factory
from drivers.serial_transport import SerialTransport

log = logging.getLogger(__name__)


class ConnectedRig:
    """Open transports and drivers of a rig; `close` undoes everything, in order."""

    def __init__(self, rig: Rig, clock: Clock) -> None:
        self.rig, self.clock = rig, clock
        self.transports: dict[str, CanTransport | SerialTransport] = {}
        self.drivers: dict[str, Driver] = {}
        self.sim: Any = None
        self.child: subprocess.Popen[bytes] | None = None
        self.workdir = tempfile.TemporaryDirectory(prefix="hexdaq-")

    async def close(self) -> None:
        for d in self.drivers.values():
            with contextlib.suppress(Exception):
                await d.close()
        for t in self.transports.values():
            with contextlib.suppress(Exception):
                await t.close()
        if self.sim is not None:
            await self.sim.stop()
        if self.child is not None:
            self.child.terminate()
            try:
                await asyncio.to_thread(self.child.wait, 5)
            except subprocess.TimeoutExpired:
                self.child.kill()
        self.workdir.cleanup()


async def _spawn_serve(
    rig: Rig, workdir: Path, timeout: float = 30.0
) -> tuple[subprocess.Popen[bytes], dict[str, Any]]:
    endpoints = workdir / "endpoints.json"
    child = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "daq.cli",
            "sim",
            "serve",
            str(rig.path),
            "--endpoints",
            str(endpoints),
        ],
        stdin=subprocess.DEVNULL,
    )
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while not endpoints.exists():
        if child.poll() is not None:
            raise InputError(
                str(rig.path), "backend", f"daq sim serve exited with status {child.returncode}"
            )
        if loop.time() > deadline:
            child.kill()
            raise InputError(
                str(rig.path), "backend", "daq sim serve did not publish its endpoints"
            )
        await asyncio.sleep(0.05)
    return child, json.loads(endpoints.read_text())


def read_endpoints(path: str | Path) -> dict[str, Any]:
    """An endpoints file of `daq sim serve`; InputError names what is missing."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(str(path), "", f"not a readable endpoints file: {exc}") from None
    for key in ("can", "serial"):
        if key not in doc:
            raise InputError(str(path), key, "missing endpoint")
    return doc


async def connect(
    rig: Rig, clock: Clock | None = None, endpoints: dict[str, Any] | None = None
) -> ConnectedRig:
    """Open every transport and driver of the rig (starting its simulator when asked to).

    `endpoints` (from `daq sim serve`) overrides the transports with a running simulator's.
    Bad configuration raises InputError naming the rig file and the key.
    """
    spec = rig.spec
    clock = clock or ScaledClock(spec.sim.speed if spec.backend != "hardware" else 1.0)
    conn = ConnectedRig(rig, clock)
    try:
        if endpoints is None and spec.backend == "sim":
            from daq.simulated import InProcessSim

            conn.sim = InProcessSim(rig, clock, Path(conn.workdir.name))
            await conn.sim.start()
            endpoints = conn.sim.endpoints()
        elif endpoints is None and spec.backend == "sim-process":
            conn.child, endpoints = await _spawn_serve(rig, Path(conn.workdir.name))
        for name, t in spec.transports.items():
            key = f"transports.{name}"
            if isinstance(t, CanTransportSpec):
                cfg = endpoints["can"] if endpoints else t.bus_config()
                tr: CanTransport | SerialTransport = CanTransport(name, cfg, clock)
                try:
                    await tr.open()
                except TransportError as exc:
                    raise InputError(str(rig.path), key, str(exc)) from None
            else:
                assert isinstance(t, SerialTransportSpec)
                port = endpoints["serial"] if endpoints else t.port
                if not os.path.exists(port):
                    raise InputError(str(rig.path), f"{key}.port", f"{port} does not exist")
                tr = SerialTransport(name, port, clock, baudrate=t.baudrate)
                try:
                    await tr.open()
                except (OSError, serial.SerialException) as exc:
                    raise InputError(
                        str(rig.path), f"{key}.port", f"cannot open {port}: {exc}"
                    ) from None
            conn.transports[name] = tr
        for name, dev in spec.devices.items():
            make = factory(dev.driver)
            try:
                driver = make(name, conn.transports[dev.transport], clock, **dev.settings)
            except (TypeError, ValueError) as exc:
                raise InputError(str(rig.path), f"devices.{name}.settings", str(exc)) from None
            await driver.open()
            conn.drivers[name] = driver
    except BaseException:
        await conn.close()
        raise
    return conn
