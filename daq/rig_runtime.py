"""Connecting to a rig: transports and drivers from a rig file, with the simulated or the real
hardware behind them chosen by `backend` alone.

- `hardware`: the transports as the rig file writes them (a socketcand daemon, SocketCAN, a USB
  serial adapter...).
- `sim`: a simulated rig in this process on a python-can virtual bus and a pty.
- `sim-process`: `daq sim serve` in a child process, serving the rig exactly as resolved (with
  `--set rig.*` overrides or a campaign's inline `[rig]`): the parent writes that rig document
  into its private temporary directory and serves it; the endpoints file the child writes names
  the socketcand hub and the pty. The clock runs at the speed the child reports (the endpoints
  file's `speed`), which must be the rig's `sim.speed`.

A served simulator's speed is the clock's: `connect` with `endpoints` (`daq probe --endpoints`)
runs at the endpoints file's `speed`, whatever the rig file's `[sim]` says (a warning tells a
difference). The sim-process child is owned through its standard input (`daq sim serve --owned`):
closing that pipe ends it quietly; Ctrl-C at the terminal reaches only the parent, which ends the
child itself; a child that does not stop within its grace is terminated (and says so), then
killed. What the child prints on stderr (a real failure, a simulator falling behind) reaches the
user unfiltered.

Every transport opens within its retry policy (`drivers.connect`); one that cannot is reported
as InputError naming the rig file and `transports.NAME` (exit status 2: nothing was acquired).
Driver settings are checked (`drivers.registry.check_settings`) before anything is opened or
started, and reported as `devices.NAME.settings.KEY`. Nothing here blocks the event loop or
leaves a thread that `asyncio.run` would wait for: cancellation (SIGINT) ends `connect` at once.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import logging
import math
import os
import stat
import subprocess
import sys
import tempfile
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import Any, TypeVar

import tomli_w

from calib import InputError
from daq.rigfile import CanTransportSpec, Rig, SerialTransportSpec
from drivers.base import Driver
from drivers.can_transport import CanTransport
from drivers.clock import Clock, ScaledClock
from drivers.connect import ConnectError
from drivers.registry import available, check_settings, factory
from drivers.serial_transport import SerialTransport
from drivers.settings import SettingsError
from drivers.stepped import SteppedClock, SteppedLoop
from drivers.transport import Transport

log = logging.getLogger(__name__)
T = TypeVar("T")
TransportSpec = CanTransportSpec | SerialTransportSpec


class ConnectedRig:
    """Open transports and drivers of a rig; `close` undoes everything, in order. `endpoints`
    are those connected to (a served simulator's, the in-process one's, or None: the rig file's
    transports)."""

    def __init__(self, rig: Rig, clock: Clock) -> None:
        self.rig, self.clock = rig, clock
        self.transports: dict[str, Transport] = {}
        self.drivers: dict[str, Driver] = {}
        self.sim: Any = None
        self.child: subprocess.Popen[bytes] | None = None
        self.endpoints: dict[str, Any] | None = None
        self.workdir = tempfile.TemporaryDirectory(prefix="hexdaq-")

    def sim_skipped(self) -> float:
        """Clock seconds an in-process simulated rig gave up so far, falling behind a scaled
        clock (0 for any other back-end)."""
        return float(getattr(getattr(self.sim, "rig", None), "skipped", 0.0) or 0.0)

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


async def _wait_exit(child: subprocess.Popen[bytes], seconds: float) -> bool:
    """Whether the child has exited within `seconds` (polled without blocking the loop)."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + seconds
    while child.poll() is None and loop.time() < deadline:
        await asyncio.sleep(0.02)
    return child.poll() is not None


async def _end_child(
    child: subprocess.Popen[bytes], grace: float = 5.0, *, terminate: bool = True
) -> None:
    """End a `daq sim serve --owned` child: close its standard input (it stops quietly), wait
    `grace` s, then terminate it (it says so on stderr: this was not meant to happen) and after
    one more second kill it; `terminate=False` kills it at once after the grace (a child still
    starting up, whose temporary files go with the parent's directory). A child that had already
    exited with a failure is logged (its own message went to stderr when it failed)."""
    if child.poll() is not None:
        if child.returncode != 0:
            log.warning(
                "daq sim serve (pid %d) had exited with status %d", child.pid, child.returncode
            )
        return
    if child.stdin is not None:
        with contextlib.suppress(OSError):
            child.stdin.close()
    if await _wait_exit(child, grace):
        return
    if terminate:
        log.warning(
            "daq sim serve (pid %d) did not stop within %g s; terminating it", child.pid, grace
        )
        child.terminate()
        if await _wait_exit(child, 1.0):
            return
    child.kill()
    await _wait_exit(child, 1.0)


def _die_with_parent() -> None:
    """In the child, before exec: ignore SIGINT (a terminal's Ctrl-C is the parent's to handle,
    even while the child starts up), and have the kernel send SIGTERM when the parent dies
    (Linux), so a `daq run` killed with SIGKILL leaves no simulator behind; elsewhere only the
    parent's end of the child's stdin closing ends it (as it does an `--owned` server)."""
    import ctypes
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def served_rig_document(rig: Rig) -> dict[str, Any]:
    """The rig as resolved (every `--set rig.*` applied, defaults filled in), as a rig-file
    document whose `geometry` is an absolute path: what a sim-process child serves."""
    doc = rig.spec.model_dump(mode="python", exclude_none=True)
    doc["geometry"] = str((rig.path.parent / rig.spec.geometry).resolve())
    return doc


def _served_speed(rig: Rig) -> float:
    speed = rig.spec.sim.speed
    assert not isinstance(speed, str)  # "max" needs backend "sim" (refused by the rig file)
    return speed


async def _spawn_serve(
    rig: Rig, workdir: Path, timeout: float = 30.0
) -> tuple[subprocess.Popen[bytes], dict[str, Any]]:
    """Start `daq sim serve --owned` on the resolved rig (written to `workdir/rig.toml`) and wait
    for its endpoints; InputError (naming the rig and `backend`) if it exits or does not publish
    them within `timeout` s, or publishes a speed other than the rig's."""
    served = workdir / "rig.toml"
    served.write_text(
        f"# the rig served for {rig.path} as resolved\n" + tomli_w.dumps(served_rig_document(rig)),
        encoding="utf-8",
    )
    endpoints = workdir / "endpoints.json"
    child = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "daq.cli",
            "sim",
            "serve",
            str(served),
            "--endpoints",
            str(endpoints),
            "--owned",
        ],
        stdin=subprocess.PIPE,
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
        doc = read_endpoints(endpoints)
        if doc["speed"] != _served_speed(rig):
            raise InputError(
                str(rig.path),
                "backend",
                f"daq sim serve runs at speed {doc['speed']:g}, not at the rig's sim.speed = "
                f"{_served_speed(rig):g}",
            )
        return child, doc
    except BaseException:
        await _end_child(child, grace=1.0, terminate=False)
        raise


def check_speed(doc: dict[str, Any], path: str | Path) -> float:
    """The `speed` of an endpoints file (the served simulator's clock speed factor); InputError
    naming the file and `speed` if it is missing or not a number in (0, 1000]."""
    speed = doc.get("speed")
    if "speed" not in doc:
        raise InputError(str(path), "speed", "missing (the served simulator's clock speed)")
    if not (
        isinstance(speed, int | float)
        and not isinstance(speed, bool)
        and math.isfinite(speed)
        and 0 < speed <= 1000
    ):
        raise InputError(str(path), "speed", f"expected a number in (0, 1000], got {speed!r}")
    return float(speed)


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
    doc["speed"] = check_speed(doc, path)
    return doc


def rig_clock(rig: Rig, endpoints: dict[str, Any] | None = None) -> Clock:
    """The clock a rig runs on: against a served simulator's endpoints, real time scaled by the
    endpoints file's `speed` (the simulator's, whatever the rig file says); else the stepped
    clock for `sim.speed = "max"` (on the running loop, which must be a SteppedLoop: see
    `run_loop`), real time on hardware, real time scaled by `sim.speed` otherwise."""
    s = rig.spec.sim
    if endpoints is not None and "speed" in endpoints:
        return ScaledClock(endpoints["speed"])
    if rig.spec.backend == "hardware" or (s.stepped and endpoints is not None):
        return ScaledClock(1.0)
    if s.stepped:
        return SteppedClock()
    assert not isinstance(s.speed, str)
    return ScaledClock(s.speed)


def _warn_speed(rig: Rig, endpoints: dict[str, Any]) -> None:
    """One warning when a simulated rig file's `sim.speed` is not the served simulator's (the
    clock follows the served one); a hardware rig file's [sim] table is not used at all."""
    if rig.spec.backend == "hardware" or "speed" not in endpoints:
        return
    ours, served = rig.spec.sim.speed, endpoints["speed"]
    if ours != served:
        said = f"'{ours}'" if isinstance(ours, str) else f"{ours:g}"
        log.warning(
            "the clock runs at %gx, the served simulator's speed; %s says sim.speed = %s",
            served,
            rig.path,
            said,
        )


def run_loop(rig: Rig, main: Coroutine[Any, Any, T], endpoints: dict | None = None) -> T:
    """Run `main` to completion on the event loop the rig's clock needs (like `asyncio.run`)."""
    stepped = rig.spec.sim.stepped and rig.spec.backend == "sim" and endpoints is None
    factory = SteppedLoop if stepped else None
    with asyncio.Runner(loop_factory=factory) as runner:
        return runner.run(main)


def live_transport(
    rig: Rig, endpoints: dict[str, Any] | None, name: str, spec: TransportSpec, clock: Clock
) -> Transport:
    """The transport a rig file's `transports.NAME` describes (or a served simulator's
    endpoints for it); a serial port that does not exist is bad input (no retries)."""
    if isinstance(spec, CanTransportSpec):
        return CanTransport(name, endpoints["can"] if endpoints else spec.bus_config(), clock)
    port = endpoints["serial"] if endpoints else spec.port
    if not os.path.lexists(port):
        raise InputError(str(rig.path), f"transports.{name}.port", f"{port} does not exist")
    return SerialTransport(name, port, clock, baudrate=spec.baudrate)


TransportFactory = Callable[[str, "TransportSpec", Clock], Transport]


async def connect(
    rig: Rig,
    clock: Clock | None = None,
    endpoints: dict[str, Any] | None = None,
    make_transport: TransportFactory | None = None,
) -> ConnectedRig:
    """Open every transport and driver of the rig (starting its simulator when asked to).

    `make_transport(name, spec, clock)` replaces the rig's own transports (a replay's); no
    simulator is started then.

    `endpoints` (from `daq sim serve`) overrides the transports with a running simulator's, and
    sets the clock's speed to its `speed` (unless `clock` is given).
    Bad configuration, or a transport that cannot be opened, raises InputError naming the rig
    file and the key.
    """
    spec = rig.spec
    eps = available()  # the installed drivers, looked up once
    for name, dev in spec.devices.items():
        try:
            check_settings(dev.driver, dev.settings, eps)
        except SettingsError as exc:
            key = f"devices.{name}.settings.{exc.key}"
            raise InputError(str(rig.path), key, exc.problem) from None
    if endpoints is not None and clock is None:
        _warn_speed(rig, endpoints)
    clock = clock or rig_clock(rig, endpoints)
    conn = ConnectedRig(rig, clock)
    try:
        if make_transport is not None:
            pass  # the traffic comes from elsewhere (a replay): no simulator, no endpoints
        elif endpoints is None and spec.backend == "sim":
            from daq.simulated import InProcessSim

            conn.sim = InProcessSim(rig, clock, Path(conn.workdir.name))
            await conn.sim.start()
            endpoints = conn.sim.endpoints()
        elif endpoints is None and spec.backend == "sim-process":
            conn.child, endpoints = await _spawn_serve(rig, Path(conn.workdir.name))
        conn.endpoints = endpoints
        make = make_transport or functools.partial(live_transport, rig, endpoints)
        for name, t in spec.transports.items():
            key = f"transports.{name}" + (".port" if t.kind == "serial" else "")
            tr = make(name, t, clock)
            try:
                await tr.open()
            except ConnectError as exc:
                raise InputError(
                    str(rig.path), key, f"cannot open {exc.endpoint}: {exc.reason}"
                ) from None
            conn.transports[name] = tr
        for name, dev in spec.devices.items():
            make = factory(dev.driver, eps)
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
