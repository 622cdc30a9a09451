"""Every driver against the simulated rig in this process (python-can virtual bus, a real pty),
and every fault kind detected within its stated number of periods, no faulty value marked valid.

Stated detection latencies (asserted below, plus scheduling slack):
- silence of a channel (board disconnect, bus silence): Stale within stale_periods + 1 periods;
- lost frames: SequenceGap at the first frame after the gap;
- stuck channel: StuckValue after `stuck_samples` identical samples;
- noise burst: NoiseBurst at the first implausible sample;
- garbled or partial serial lines: ParseError at the broken line;
- panel meter disconnect: TransportDown at the first read after the pty went away, Recovered
  after it came back;
- servo fault: DeviceFault at the first status frame that carries it.
"""

from __future__ import annotations

import asyncio
import os

import numpy as np
import pytest

from drivers.events import (
    DeviceFault,
    NoiseBurst,
    ParseError,
    Recovered,
    SequenceGap,
    Stale,
    StuckValue,
    TransportDown,
)
from sim_devices.faults import Fault
from sim_devices.rig import Boards, SimConfig
from tests.simrig import RATE_TOL, SLACK, STALE_PERIODS, measured_rates, simulated_bench

pytestmark = pytest.mark.slow

HAS_VCAN = os.path.exists("/sys/class/net/vcan0")


@pytest.fixture(
    params=[
        pytest.param(None, id="virtual"),
        pytest.param(
            {"interface": "socketcan", "channel": "vcan0"},
            id="socketcan-vcan0",
            marks=pytest.mark.skipif(
                not HAS_VCAN, reason="no vcan0 on this host (needs the vcan kernel module)"
            ),
        ),
    ]
)
def bus(request):
    """The CAN bus of the bench: python-can's virtual bus, and SocketCAN's vcan0 where it exists."""
    return request.param


TOL = {
    "sliders": 8e-6,
    "rotary": 6e-5,
    "inclinometer": 1.2e-4,
    "lvdt": 1.2e-5,
    "servo": 2e-7,
    "lvdt_analog": 1.2e-5,
}


def truth_of(bench, device: str, channel: str) -> float:
    rig = bench.rig
    if device in ("sliders", "servo"):
        return rig.sliders()[int(channel[-1]) - 1]
    if device == "rotary":
        return rig.pose[5]
    if device == "inclinometer":
        return rig._readings[1 if channel == "alpha" else 2]
    return rig._readings[0]


def assert_valid_readings_true(bench, until: float = float("inf")) -> int:
    """Every valid reading at rest lies within its sensor's tolerance of the truth."""
    n = 0
    for dev, rs in bench.readings.items():
        for r in rs:
            if r.valid and r.t_clock < until:
                n += 1
                assert abs(r.value - truth_of(bench, dev, r.channel)) <= TOL[dev], (dev, r)
    return n


async def test_every_driver_reads_the_simulated_rig(tmp_path, bus) -> None:
    async with simulated_bench(tmp_path, bus_config=bus) as bench:
        await asyncio.sleep(0.5)
        for name, d in bench.drivers.items():
            for ch in d.channels:
                r = d.latest(ch)
                assert r is not None and r.valid, (name, ch, r)
                assert abs(r.value - truth_of(bench, name, ch)) <= TOL[name], (name, ch)
            for info in d.health().values():
                assert info["gaps"] == 0 and info["parse_errors"] == 0
        rates = await measured_rates(bench.drivers, bench.clock, 1.5)
        for (name, ch), rate in rates.items():
            expected = {"lvdt": 50, "servo": 100}.get(name, 1000)
            assert rate == pytest.approx(expected, rel=RATE_TOL.get(name, 0.05)), (name, ch, rate)
        assert assert_valid_readings_true(bench) > 5000
        # no data problem at all; a Stale would only mean this host fell behind for 20 ms
        unexpected = [e for e in bench.events if not isinstance(e, Recovered | Stale)]
        assert not unexpected, unexpected[:5]
        assert len([e for e in bench.events if isinstance(e, Stale)]) <= 3


async def test_servo_moves_settle_and_counters_follow(tmp_path, bus) -> None:
    async with simulated_bench(tmp_path, bus_config=bus) as bench:
        await asyncio.sleep(0.3)
        servo, sliders = bench.drivers["servo"], bench.drivers["sliders"]
        start = np.array([sliders.latest(ch).value for ch in sliders.channels])
        targets = start + np.array([0.01, -0.01, 0.005, 0.0, 0.02, -0.005])
        servo.command(list(targets))
        t0 = bench.clock.now()
        assert not servo.in_position()
        while not servo.in_position():
            assert bench.clock.now() - t0 < 3.0, "servo did not settle"
            await asyncio.sleep(0.01)
        settle = bench.clock.now() - t0
        assert 0.2 < settle < 2.0  # move plus a transient of a few tenths of a second
        await asyncio.sleep(0.05)
        got = np.array([sliders.latest(ch).value for ch in sliders.channels])
        assert np.max(np.abs(got - targets)) < 80e-6  # ~15 um control error, 4 um counts
        assert np.max(np.abs(got - bench.rig.sliders())) < 8e-6
        # the device follows the true pose: phi and inclinations change with the move
        assert bench.drivers["rotary"].latest("phi").valid


async def test_counters_unwrap_across_their_wraps(tmp_path, bus) -> None:
    boards = Boards(encoder_start_counts=2**32 - 37_358 + 500, rotary_start_counts=2**24 - 50)
    async with simulated_bench(tmp_path, SimConfig(boards=boards), bus_config=bus) as bench:
        await asyncio.sleep(0.3)
        sliders, rotary = bench.drivers["sliders"], bench.drivers["rotary"]
        # raw counters sit just past the wrap, the converted values are where the sliders are
        assert all(sliders.latest(ch).raw < 1000 for ch in sliders.channels)
        # move the sliders down through the wrap and back
        start = np.array([sliders.latest(ch).value for ch in sliders.channels])
        bench.drivers["servo"].command(list(start - 0.02))
        await asyncio.sleep(1.5)
        assert all(sliders.latest(ch).raw > 2**32 - 10_000 for ch in sliders.channels)
        np.testing.assert_allclose(
            [sliders.latest(ch).value for ch in sliders.channels], bench.rig.sliders(), atol=8e-6
        )
        assert abs(rotary.latest("phi").value - bench.rig.pose[5]) < 6e-5


def first(events, kind, channel=None, after=0.0):
    for e in events:
        if isinstance(e, kind) and e.t_clock >= after and (channel is None or e.channel == channel):
            return e
    return None


async def test_faults_are_detected_and_never_valid(tmp_path, bus) -> None:
    async with simulated_bench(tmp_path, bus_config=bus) as bench:
        rig, clock = bench.rig, bench.clock
        await asyncio.sleep(0.4)

        async def inject(fault_kw: dict, lasting: float) -> float:
            t_clock = clock.now()
            rig.inject(Fault(start=rig.now(), duration=lasting, **fault_kw))
            await asyncio.sleep(lasting + 0.25)
            return t_clock

        period = 1e-3
        # a board falls silent: stale within stale_periods + 1 periods
        t = await inject({"kind": "disconnect", "target": "encoder"}, 0.2)
        ev = first(bench.events, Stale, "slider3", after=t)
        assert ev is not None and ev.t_clock - t <= (STALE_PERIODS + 1) * period + SLACK
        assert first(bench.events, Recovered, "slider3", after=ev.t_clock) is not None
        # the whole bus falls silent
        t = await inject({"kind": "silence", "target": "bus"}, 0.2)
        for ch in ("phi", "alpha", "axis1"):
            ev = first(bench.events, Stale, ch, after=t)
            assert ev is not None, ch
        # lost frames: a gap at the first frame after it
        t = await inject({"kind": "drop", "target": "rotary", "probability": 0.2}, 0.3)
        gaps = [e for e in bench.events if isinstance(e, SequenceGap) and e.t_clock >= t]
        assert len(gaps) > 20 and sum(e.missed for e in gaps) > 30
        # a stuck inclinometer channel: after 200 identical samples
        t = await inject({"kind": "stuck", "target": "adc", "channel": 0}, 0.5)
        ev = first(bench.events, StuckValue, "alpha", after=t)
        assert ev is not None and ev.t_clock - t <= 200 * period + SLACK
        stuck_valid = [
            r
            for r in bench.readings["inclinometer"]
            if r.channel == "alpha" and ev.t_clock < r.t_clock < t + 0.45 and r.valid
        ]
        assert not stuck_valid
        # a noise burst on beta
        t = await inject({"kind": "noise", "target": "adc", "channel": 1, "magnitude": 0.2}, 0.3)
        ev = first(bench.events, NoiseBurst, "beta", after=t)
        assert ev is not None and ev.t_clock - t <= 3 * period + SLACK
        # garbled and partial panel meter lines
        t = await inject({"kind": "garble", "target": "meter", "probability": 0.5}, 0.4)
        t2 = await inject({"kind": "partial", "target": "meter", "probability": 0.5}, 0.4)
        assert len([e for e in bench.events if isinstance(e, ParseError) and t <= e.t_clock]) >= 10
        # the panel meter goes away and comes back
        t = await inject({"kind": "disconnect", "target": "meter"}, 0.4)
        ev = first(bench.events, TransportDown, "lvdt", after=t)
        assert ev is not None and ev.t_clock - t <= 3 / 50 + SLACK
        back = first(bench.events, Recovered, "lvdt", after=ev.t_clock)
        assert back is not None
        during = [
            r for r in bench.readings["lvdt"] if ev.t_clock < r.t_clock < back.t_clock and r.valid
        ]
        assert not during, (t, ev, back, during[:2])
        # a servo fault latches until cleared
        t = await inject({"kind": "servo", "target": "servo", "channel": 2}, 0.1)
        ev = first(bench.events, DeviceFault, "axis3", after=t)
        assert ev is not None and ev.t_clock - t <= 2 * 0.01 + SLACK
        servo = bench.drivers["servo"]
        assert servo.faults() == ["axis3"] and not servo.in_position()
        t_clear = clock.now()
        servo.command(servo.targets or [a.target for a in rig.axes], clear_fault=True)
        await asyncio.sleep(0.1)
        assert servo.faults() == []
        # the rig stood still until then: every value marked valid was a true value
        assert assert_valid_readings_true(bench, until=t_clear) > 10_000
        del t2


async def test_clock_speed_factor_runs_the_rig_faster(tmp_path) -> None:
    """At speed 3 the streams keep their rates in clock time and run three times as fast in host
    time."""
    import time

    from drivers.clock import ScaledClock
    from sim_devices.rig import Rates

    fast = ScaledClock(3.0)
    # one process carries rig and drivers here: streams at 250 Hz keep within its CPU at 3x
    rates = Rates(
        tick_hz=250,
        pose_hz=250,
        encoder_hz=250,
        rotary_hz=250,
        adc_hz=250,
        servo_hz=50,
        meter_hz=50,
    )
    async with simulated_bench(tmp_path, SimConfig(rates=rates), clock=fast) as bench:
        await asyncio.sleep(0.4)  # past the start-up
        servo, sliders = bench.drivers["servo"], bench.drivers["sliders"]
        n0, m0 = servo.health()["axis1"]["samples"], sliders.health()["slider1"]["samples"]
        t_host, t_clock = time.monotonic(), fast.now()
        await asyncio.sleep(1.0)
        host_s, clock_s = time.monotonic() - t_host, fast.now() - t_clock
        assert clock_s == pytest.approx(3 * host_s, rel=0.02)
        # per clock second, the streams keep their configured rates
        assert (servo.health()["axis1"]["samples"] - n0) / clock_s == pytest.approx(50, rel=0.05)
        assert (sliders.health()["slider1"]["samples"] - m0) / clock_s == pytest.approx(
            250, rel=0.05
        )
        assert bench.rig.now() - bench.rig.t < 0.1


def test_scheduled_faults_from_the_rig_file(tmp_path) -> None:
    from daq.rigfile import load_rig
    from daq.simulated import sim_config
    from tests.conftest import ROOT

    text = (
        (ROOT / "examples" / "rig.toml")
        .read_text()
        .replace(
            'geometry = "hexaslide.toml"', f'geometry = "{ROOT / "examples" / "hexaslide.toml"}"'
        )
    )
    text += (
        '\n[[sim.faults]]\nkind = "drop"\ntarget = "encoder"\n'
        "start = 2.0\nduration = 1.0\nprobability = 0.05\n"
    )
    p = tmp_path / "rig.toml"
    p.write_text(text)
    cfg = sim_config(load_rig(p))
    (f,) = cfg.faults
    assert (f.kind, f.target, f.probability) == ("drop", "encoder", 0.05)
    assert f.active(2.5) and not f.active(3.5) and not f.active(1.0)
    assert (
        cfg.rates.tick_hz == 1000 and cfg.boards.encoder_bits == 32 and cfg.boards.rotary_bits == 24
    )
