"""The drivers against `daq sim serve` in another process: CAN through the socketcand hub with
python-can's socketcand client, the panel meter through a real pty; then the simulator dies."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.can_transport import CanTransport
from drivers.clock import ScaledClock
from drivers.events import Stale, TransportDown
from drivers.serial_transport import SerialTransport
from sim_devices.rig import SimConfig
from tests.conftest import ROOT
from tests.simrig import assert_stale_in_time, driver_set, measured_rates

pytestmark = pytest.mark.slow
RIG = ROOT / "examples" / "rig.toml"


def start_serve(tmp_path: Path) -> tuple[subprocess.Popen[bytes], dict]:
    endpoints = tmp_path / "endpoints.json"
    child = subprocess.Popen(
        [sys.executable, "-m", "daq.cli", "sim", "serve", str(RIG), "--endpoints", str(endpoints)],
        stdin=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 30
    while not endpoints.exists():
        assert child.poll() is None, "daq sim serve exited"
        assert time.monotonic() < deadline, "no endpoints file"
        time.sleep(0.05)
    return child, json.loads(endpoints.read_text())


async def test_drivers_across_processes_and_simulator_death(tmp_path: Path) -> None:
    child, ep = start_serve(tmp_path)
    try:
        assert ep["can"]["interface"] == "socketcand" and ep["can"]["host"] == "127.0.0.1"
        assert os.path.islink(ep["serial"]) and os.readlink(ep["serial"]).startswith("/dev/pts/")
        clock = ScaledClock(1.0)
        bus = CanTransport("can", ep["can"], clock)
        await bus.open()
        ser = SerialTransport("lvdt", ep["serial"], clock)
        await ser.open()
        # two processes on a loaded host: the simulator's frames come through TCP in bursts, with
        # gaps of a few tens of ms; a channel is stale after 50 ms of silence here
        drivers = driver_set(bus, ser, clock, SimConfig(), stale_periods=50)
        events: list = []
        for d in drivers.values():
            await d.open()
        queues = [d.events() for d in drivers.values()]
        await asyncio.sleep(0.5)
        rates = await measured_rates(drivers, clock, 1.5)
        for name, d in drivers.items():
            h = d.health()
            for ch in d.channels:
                r = d.latest(ch)
                assert r is not None and r.valid, (name, ch)
                expected = {"lvdt": 50, "servo": 100}.get(name, 1000)
                # per second of source time: the frames' stamps for CAN, arrival for the pty
                assert rates[(name, ch)] == pytest.approx(expected, rel=0.02), (name, ch, rates)
                assert h[ch]["gaps"] == 0 and h[ch]["stale_events"] == 0, (name, ch, h[ch])
        sliders = drivers["sliders"]
        lam = np.array([sliders.latest(ch).value for ch in sliders.channels])
        np.testing.assert_allclose(lam, 0.1494, atol=2e-4)  # home, within the servo's error
        assert abs(drivers["lvdt"].latest("lvdt").value) < 0.0127
        # a move commanded across processes settles
        servo = drivers["servo"]
        servo.command(list(lam + 0.005))
        t0 = clock.now()
        while not servo.in_position():
            assert clock.now() - t0 < 3.0
            await asyncio.sleep(0.01)
        await asyncio.sleep(0.05)
        got = np.array([sliders.latest(ch).value for ch in sliders.channels])
        np.testing.assert_allclose(got, lam + 0.005, atol=8e-5)
        # the simulator dies: CAN channels go stale (python-can's client does not notice by
        # itself: the bus falls quiet, the watchdog sees it), the pty reads end of file; no value
        # is valid afterwards
        t_kill = clock.now()
        child.send_signal(signal.SIGKILL)
        child.wait(5)
        await asyncio.sleep(1.0)
        for q in queues:
            while not q.empty():
                events.append(q.get_nowait())
        for name, ch in (("sliders", "slider1"), ("rotary", "phi"), ("inclinometer", "alpha")):
            (ev,) = [e for e in events if isinstance(e, Stale) and e.channel == ch]
            assert ev.t_source is None and ev.t_clock > t_kill, ev  # no frame came to prove it
            assert_stale_in_time(ev, drivers[name])
        assert any(isinstance(e, TransportDown) and e.channel == "lvdt" for e in events)
        for d in drivers.values():
            for ch in d.channels:
                assert not d.latest(ch).valid, (d.name, ch)
        for d in drivers.values():
            await d.close()
        await ser.close()
        await bus.close()
    finally:
        if child.poll() is None:
            child.kill()


def test_probe_against_a_running_serve(tmp_path: Path) -> None:
    child, _ = start_serve(tmp_path)
    try:
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "daq.cli",
                "probe",
                str(RIG),
                "--endpoints",
                str(tmp_path / "endpoints.json"),
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert out.returncode == 0, out.stderr
        doc = json.loads(out.stdout)
        assert doc["healthy"] and len(doc["channels"]) == 17
        assert {c["channel"] for c in doc["channels"]} >= {
            "slider1",
            "phi",
            "alpha",
            "beta",
            "lvdt",
            "axis6",
        }
    finally:
        child.send_signal(signal.SIGTERM)
        assert child.wait(10) == 130  # interrupted (SIGINT and SIGTERM alike)
        assert not (tmp_path / "endpoints.json").exists()  # withdrawn on a clean exit
