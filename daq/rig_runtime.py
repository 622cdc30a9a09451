"""Connecting to a rig: transports and drivers from a rig file, with the simulated or the real
hardware behind them chosen by `backend` alone.

- `hardware`: the transports as the rig file writes them (a socketcand daemon, SocketCAN, a USB
  serial adapter...).
- `sim`: a simulated rig in this process on a python-can virtual bus and a pty.
- `sim-process`: `daq sim serve` in a child process; the endpoints file it writes names the
  socketcand hub and the pty.

Every transport opens within its retry policy (`drivers.connect`); one that cannot is reported
as InputError naming the rig file and `transports.NAME` (exit status 2: nothing was acquired).
Driver settings are checked (`drivers.registry.check_settings`) before anything is opened or
started, and reported as `devices.NAME.settings.KEY`. Nothing here blocks the event loop or
leaves a thread that `asyncio.run` would wait for: cancellation (SIGINT) ends `connect` at once.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import stat
import subprocess
import sys
import tempfile
from collections.abc import Coroutine
from pathlib import Path
from typing import Any, TypeVar

from calib import InputError
from daq.rigfile import CanTransportSpec, Rig, SerialTransportSpec
from drivers.base import Driver
from drivers.can_transport import CanTransport
from drivers.clock import Clock, ScaledClock
from drivers.connect import ConnectError
from drivers.registry import check_settings, factory
from drivers.serial_transport import SerialTransport
from drivers.settings import SettingsError
from drivers.stepped import SteppedClock, SteppedLoop

log = logging.getLogger(__name__)
T = TypeVar("T")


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
            await _end_child(self.child)
        self.workdir.cleanup()


async def _end_child(child: subprocess.Popen[bytes], grace: float = 5.0) -> None:
    """Terminate a child process, waiting for it (without blocking the loop) `grace` s before
    killing it."""
    if child.poll() is None:
        child.terminate()
    loop = asyncio.get_running_loop()
    deadline = loop.time() + grace
    while child.poll() is None and loop.time() < deadline:
        await asyncio.sleep(0.02)
    if child.poll() is None:
        child.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            child.wait(1.0)


def _die_with_parent() -> None:
    """In the child, before exec: have the kernel send SIGTERM when the parent dies (Linux), so a
    `daq run` killed with SIGKILL leaves no simulator behind. Elsewhere, nothing is done."""
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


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
        preexec_fn=_die_with_parent,
    )
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    try:
        while not endpoints.exists():
            if child.poll() is not None:
                raise InputError(
                    str(rig.path), "backend", f"daq sim serve exited with status {child.returncode}"
                )
            if loop.time() > deadline:
                raise InputError(
                    str(rig.path), "backend", "daq sim serve did not publish its endpoints"
                )
            await asyncio.sleep(0.05)
        return child, read_endpoints(endpoints)
    except BaseException:
        await _end_child(child, grace=1.0)
        raise


def read_endpoints(path: str | Path) -> dict[str, Any]:
    """An endpoints file of `daq sim serve`; InputError names what is missing or wrong. Only a
    regular file is opened (a FIFO would block)."""
    path = Path(path)
    try:
        if not stat.S_ISREG(path.stat().st_mode):
            raise InputError(str(path), "", "not a regular file, expected an endpoints file")
        doc = json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise InputError(str(path), "", "no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise InputError(str(path), "", f"not a readable endpoints file: {why}") from None
    if not isinstance(doc, dict):
        raise InputError(str(path), "", "expected a JSON object with 'can' and 'serial'")
    for key in ("can", "serial"):
        if key not in doc:
            raise InputError(str(path), key, "missing endpoint")
    if not isinstance(doc["can"], dict) or not isinstance(doc["can"].get("interface"), str):
        raise InputError(str(path), "can", "expected an object with an 'interface'")
    if not isinstance(doc["serial"], str):
        raise InputError(str(path), "serial", "expected the path of the serial port")
    return doc


def rig_clock(rig: Rig, endpoints: dict[str, Any] | None = None) -> Clock:
    """The clock a rig runs on: the stepped clock for `sim.speed = "max"` (on the running loop,
    which must be a SteppedLoop: see `run_loop`), real time on hardware or against a served
    simulator's endpoints when the rig asks for the stepped clock, else real time scaled by
    `sim.speed`."""
    s = rig.spec.sim
    if rig.spec.backend == "hardware" or (s.stepped and endpoints is not None):
        return ScaledClock(1.0)
    if s.stepped:
        return SteppedClock()
    assert not isinstance(s.speed, str)
    return ScaledClock(s.speed)


def run_loop(rig: Rig, main: Coroutine[Any, Any, T], endpoints: dict | None = None) -> T:
    """Run `main` to completion on the event loop the rig's clock needs (like `asyncio.run`)."""
    stepped = rig.spec.sim.stepped and rig.spec.backend == "sim" and endpoints is None
    factory = SteppedLoop if stepped else None
    with asyncio.Runner(loop_factory=factory) as runner:
        return runner.run(main)


async def connect(
    rig: Rig, clock: Clock | None = None, endpoints: dict[str, Any] | None = None
) -> ConnectedRig:
    """Open every transport and driver of the rig (starting its simulator when asked to).

    `endpoints` (from `daq sim serve`) overrides the transports with a running simulator's.
    Bad configuration, or a transport that cannot be opened, raises InputError naming the rig
    file and the key.
    """
    spec = rig.spec
    for name, dev in spec.devices.items():
        try:
            check_settings(dev.driver, dev.settings)
        except SettingsError as exc:
            key = f"devices.{name}.settings.{exc.key}"
            raise InputError(str(rig.path), key, exc.problem) from None
    clock = clock or rig_clock(rig, endpoints)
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
            else:
                assert isinstance(t, SerialTransportSpec)
                port = endpoints["serial"] if endpoints else t.port
                if not os.path.lexists(port):  # a wrong path is bad input: no retries
                    raise InputError(str(rig.path), f"{key}.port", f"{port} does not exist")
                tr = SerialTransport(name, port, clock, baudrate=t.baudrate)
                key = f"{key}.port"
            try:
                await tr.open()
            except ConnectError as exc:
                raise InputError(
                    str(rig.path), key, f"cannot open {exc.endpoint}: {exc.reason}"
                ) from None
            conn.transports[name] = tr
        for name, dev in spec.devices.items():
            make = factory(dev.driver)
            try:
                driver = make(name, conn.transports[dev.transport], clock, **dev.settings)
            except SettingsError as exc:
                key = f"devices.{name}.settings.{exc.key}"
                raise InputError(str(rig.path), key, exc.problem) from None
            except (TypeError, ValueError) as exc:
                raise InputError(str(rig.path), f"devices.{name}.settings", str(exc)) from None
            await driver.open()
            conn.drivers[name] = driver
    except BaseException:
        await conn.close()
        raise
    return conn
