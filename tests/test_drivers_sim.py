"""Every driver against the simulated rig in this process (python-can virtual bus, a real pty),
and every fault kind, each alone, detected within its stated latency, no faulty value valid.

Latencies are measured in clock time at the source: a fault starts at a rig time, which is a
clock time (`inject`), and each frame carries its tick's time, so an event's `t_source` says
when the rig produced the sample that revealed it - whatever the host's delay in delivering it.
Stated latencies (asserted below, with EPS = 0.1 ms for rebuilding source times, well under
the 1 ms period):

- lost frames: SequenceGap at the first frame after the gap, `missed` = the frames lost;
- duplicated frames: DuplicateFrame for each repeat, never a SequenceGap;
- stuck channel: StuckValue within `stuck_samples` periods of the fault's start;
- noise burst: NoiseBurst at the first implausible sample;
- ADC over-range, LVDT beyond its range, servo fault: DeviceFault at the first frame or line
  that carries it;
- garbled and partial serial lines: one ParseError per broken line, partial ones flagged;
- silence (board disconnect, bus silence, a channel that never delivers): Stale from the
  watchdog check first due after `stale_periods` periods of silence (`assert_stale_in_time`),
  counted from the last sample, which is the last frame before the fault;
- panel meter disconnect: TransportDown within one meter period of the pty going away,
  Recovered after it came back.
"""

from __future__ import annotations

import asyncio
import math
import os

import numpy as np
import pytest

from drivers.events import (
    DeviceFault,
    DuplicateFrame,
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
from tests.simrig import (
    EPS,
    assert_stale_in_time,
    drained,
    inject,
    meter_lines_read,
    rig_rates,
    rig_sleep,
    samples_until,
    simulated_bench,
    truth_at,
)

pytestmark = pytest.mark.slow

HAS_VCAN = os.path.exists("/sys/class/net/vcan0")
PERIOD = 1e-3  # the boards' frame period (1 kHz)
SERVO_PERIOD = 1e-2  # status frames at 100 Hz
METER_PERIOD = 1 / 50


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
RATES = {"lvdt": 50, "servo": 100}  # others 1000 Hz


def truth_of(bench, device: str, r) -> float:
    """What a reading should have read: the rig's truth at the tick a CAN frame was taken; for
    the serial meter's lines (no source time), the truth now (the rig must be at rest)."""
    sliders, phi, (length, alpha, beta) = (
        (bench.rig.sliders(), bench.rig.pose[5], bench.rig._readings)
        if device == "lvdt"
        else truth_at(bench, r)
    )
    if device in ("sliders", "servo"):
        return sliders[int(r.channel[-1]) - 1]
    if device == "rotary":
        return phi
    if device == "inclinometer":
        return alpha if r.channel == "alpha" else beta
    return length


def assert_valid_readings_true(bench) -> int:
    """Every valid reading lies within its sensor's tolerance of the truth (`truth_of`)."""
    n = 0
    for dev, rs in bench.readings.items():
        for r in rs:
            if r.valid:
                n += 1
                assert abs(r.value - truth_of(bench, dev, r)) <= TOL[dev], (dev, r)
    return n


def of(events, kind, channel=None, after=-math.inf):
    return [
        e
        for e in events
        if isinstance(e, kind) and (channel is None or e.channel == channel) and e.t_clock >= after
    ]


def first(events, kind, channel=None, after=-math.inf):
    found = of(events, kind, channel, after)
    return found[0] if found else None


def readings_of(bench, device: str, channel: str, lo=-math.inf, hi=math.inf):
    """Readings of a channel whose source time lies in [lo, hi)."""
    return [r for r in bench.readings[device] if r.channel == channel and lo <= r.t_source < hi]


async def settled(bench, targets, timeout: float = 5.0) -> float:
    """Wait (in rig time) until every simulated axis has these targets and is in position; then
    a checkpoint."""
    rig = bench.rig
    end = rig.t + timeout

    def done() -> bool:
        on = all(abs(st.target - x) < 1e-6 for st, x in zip(rig.axes, targets, strict=True))
        return on and all(st.in_position(rig.cfg.servo) for st in rig.axes)

    while not done():
        assert rig.t < end, "the simulated axes did not settle"
        await asyncio.sleep(0.005)
    await rig_sleep(bench, 0.05)
    return await drained(bench)


async def test_every_driver_reads_the_simulated_rig(tmp_path, bus) -> None:
    """At rest and without faults: every channel valid and true, at its rate (counted in rig
    time between checkpoints: a frame more or less at either end), no event at all."""
    async with simulated_bench(tmp_path, bus_config=bus) as bench:
        await rig_sleep(bench, 0.5)
        await drained(bench)
        for name, d in bench.drivers.items():
            for ch in d.channels:
                r = d.latest(ch)
                assert r is not None and r.valid, (name, ch, r)
                assert abs(r.value - truth_of(bench, name, r)) <= TOL[name], (name, ch)
        rates, span = await rig_rates(bench, 1.5)
        assert len(rates) == 16  # every CAN channel
        for (name, ch), rate in rates.items():
            expected = RATES.get(name, 1000)
            assert abs(rate - expected) * span <= 1.0 + 1e-6, (name, ch, rate, span)
        # the meter: every line the rig wrote and the driver read is a sample, and the rig
        # wrote 50 a second of rig time
        read = meter_lines_read(bench)
        assert bench.drivers["lvdt"].health()["lvdt"]["samples"] == read["ok"] > 70
        assert abs(bench.rig.counts[("meter", "ok")] - 50 * bench.rig.t) <= 1
        for name, d in bench.drivers.items():
            for ch, info in d.health().items():
                problems = ("gaps", "duplicates", "parse_errors", "faults", "stale_events")
                assert all(info[k] == 0 for k in problems), (name, ch, info)
                assert info["dropped_readings"] == info["dropped_events"] == 0
        assert assert_valid_readings_true(bench) > 5000
        assert bench.events == [], bench.events[:5]  # not a single Stale either


async def test_servo_moves_settle_and_counters_follow(tmp_path, bus) -> None:
    async with simulated_bench(tmp_path, bus_config=bus) as bench:
        await rig_sleep(bench, 0.3)
        await drained(bench)
        servo, sliders = bench.drivers["servo"], bench.drivers["sliders"]
        start = np.array([sliders.latest(ch).value for ch in sliders.channels])
        targets = start + np.array([0.01, -0.01, 0.005, 0.0, 0.02, -0.005])
        servo.command(list(targets))
        assert not servo.in_position()
        end = bench.rig.t + 3.0
        while not servo.in_position():
            assert bench.rig.t < end, "servo did not settle"
            await asyncio.sleep(0.005)
        # the status frames that said so were produced this long after the rig got the command
        t_cmd = bench.rig.command_t + bench.rig._start
        settle = max(servo.latest(ch).t_source for ch in servo.channels) - t_cmd
        assert 0.2 < settle < 2.0  # move plus a transient of a few tenths of a second
        await settled(bench, targets)
        got = [sliders.latest(ch) for ch in sliders.channels]
        assert max(abs(r.value - x) for r, x in zip(got, targets, strict=True)) < 80e-6
        for i, r in enumerate(got):  # ~15 um control error above, 4 um counts here
            assert abs(r.value - truth_at(bench, r)[0][i]) < 8e-6
        # the device follows the true pose: phi changes with the move and is read true
        phi = bench.drivers["rotary"].latest("phi")
        assert phi.valid and abs(phi.value - truth_at(bench, phi)[1]) < 6e-5


async def test_counters_unwrap_across_their_wraps(tmp_path, bus) -> None:
    boards = Boards(encoder_start_counts=2**32 - 37_358 + 500, rotary_start_counts=2**24 - 50)
    async with simulated_bench(tmp_path, SimConfig(boards=boards), bus_config=bus) as bench:
        await rig_sleep(bench, 0.3)
        await drained(bench)
        sliders, rotary = bench.drivers["sliders"], bench.drivers["rotary"]
        # raw counters sit just past the wrap, the converted values are where the sliders are
        assert all(sliders.latest(ch).raw < 1000 for ch in sliders.channels)
        # move the sliders down through the wrap (5 mm, 1250 counts: all six together move the
        # platform by less than the LVDT's range); compare once the rig stands still again
        start = np.array([sliders.latest(ch).value for ch in sliders.channels])
        bench.drivers["servo"].command(list(start - 0.005))
        await settled(bench, start - 0.005)
        assert all(sliders.latest(ch).raw > 2**32 - 1_000 for ch in sliders.channels)
        # each reading against the truth at the tick it was taken
        for i, ch in enumerate(sliders.channels):
            r = sliders.latest(ch)
            assert abs(r.value - truth_at(bench, r)[0][i]) <= 8e-6, (ch, r)
        phi = rotary.latest("phi")
        assert abs(phi.value - truth_at(bench, phi)[1]) < 6e-5
        assert not of(bench.events, SequenceGap) and not of(bench.events, Stale)


# -- each fault kind alone -------------------------------------------------------------------


async def test_board_disconnect_goes_stale_and_recovers(tmp_path) -> None:
    async with simulated_bench(tmp_path) as bench:
        await rig_sleep(bench, 0.3)
        start, end = await inject(bench, 0.2, kind="disconnect", target="encoder")
        sliders = bench.drivers["sliders"]
        for i, ch in enumerate(sliders.channels):
            (ev,) = of(bench.events, Stale, ch)
            assert_stale_in_time(ev, sliders)  # proven by the other boards' frames
            last = readings_of(bench, "sliders", ch, hi=start)[-1]
            assert start - PERIOD - EPS <= last.t_source < start + EPS  # the last before it
            assert ev.t_source is not None and ev.silent_since == last.t_source
            assert not readings_of(bench, "sliders", ch, start + EPS, end - EPS)
            back = first(bench.events, Recovered, ch, after=ev.t_clock)
            assert back is not None and back.t_source >= end - EPS
            (gap,) = of(bench.events, SequenceGap, ch)
            assert gap.missed == bench.rig.counts[("silent", f"enc{i}")] > 150
        assert {e.driver for e in bench.events} == {"sliders"}
        assert sliders.health()["slider1"]["stale_events"] == 1


async def test_bus_silence_makes_every_can_channel_stale(tmp_path) -> None:
    async with simulated_bench(tmp_path) as bench:
        await rig_sleep(bench, 0.3)
        # long enough to be seen on a loaded host, whose stalls make the watchdog count afresh
        start, _ = await inject(bench, 1.0, kind="silence", target="bus")
        for name, d in bench.drivers.items():
            for ch in d.channels:
                stale = of(bench.events, Stale, ch)
                if name == "lvdt":
                    assert not stale  # the serial line is not on the bus
                    continue
                assert len(stale) == 1, (name, ch)
                assert stale[0].t_source is None  # no frame at all: the watchdog saw it
                assert_stale_in_time(stale[0], d)
                last = readings_of(bench, name, ch, hi=start)[-1]
                period = SERVO_PERIOD if name == "servo" else PERIOD
                assert start - period - EPS <= last.t_source < start + EPS, (name, ch)
                assert first(bench.events, Recovered, ch, after=stale[0].t_clock) is not None


async def test_a_channel_that_never_delivers_goes_stale(tmp_path) -> None:
    silent = SimConfig(faults=(Fault(kind="disconnect", target="rotary", start=0.0),))
    async with simulated_bench(tmp_path, silent) as bench:
        await rig_sleep(bench, 0.3)
        await drained(bench)
        rotary = bench.drivers["rotary"]
        (ev,) = of(bench.events, Stale, "phi")
        assert_stale_in_time(ev, rotary)
        assert rotary.latest("phi") is None and rotary.health()["phi"]["samples"] == 0
        assert rotary.health()["phi"]["status"] == "stale"
        assert {e.channel for e in bench.events} == {"phi"}


async def test_lost_frames_are_counted_at_the_first_frame_after(tmp_path) -> None:
    async with simulated_bench(tmp_path) as bench:
        await rig_sleep(bench, 0.3)
        await inject(bench, 0.3, kind="drop", target="rotary", probability=0.2)
        gaps = of(bench.events, SequenceGap, "phi")
        lost = bench.rig.counts[("dropped", "rot")]
        assert lost > 20 and sum(g.missed for g in gaps) == lost
        phi = readings_of(bench, "rotary", "phi")
        by_source = {r.t_source: k for k, r in enumerate(phi)}
        for g in gaps:  # reported with the first frame after the lost ones
            k = by_source[g.t_source]
            assert abs(phi[k].t_source - phi[k - 1].t_source - (g.missed + 1) * PERIOD) < EPS
        assert not of(bench.events, Stale) and {e.channel for e in bench.events} == {"phi"}


async def test_duplicated_frames_are_reported_as_duplicates(tmp_path) -> None:
    async with simulated_bench(tmp_path) as bench:
        await rig_sleep(bench, 0.3)
        t0 = await drained(bench)
        await inject(bench, 0.3, kind="duplicate", target="encoder", probability=0.3)
        t1 = await drained(bench)
        n0, n1 = samples_until(bench, t0), samples_until(bench, t1)
        sliders = bench.drivers["sliders"]
        for i, ch in enumerate(sliders.channels):
            dups = of(bench.events, DuplicateFrame, ch)
            assert len(dups) == bench.rig.counts[("duplicated", f"enc{i}")] > 30
            assert sliders.health()[ch]["duplicates"] == len(dups)
            # a repeated frame is not a new sample: one sample a tick, as without the fault
            assert n1[("sliders", ch)] - n0[("sliders", ch)] == round((t1 - t0) * 1e3)
        assert not of(bench.events, SequenceGap)
        assert {type(e) for e in bench.events} == {DuplicateFrame}


async def test_stuck_inclinometer_channel(tmp_path) -> None:
    async with simulated_bench(tmp_path) as bench:
        await rig_sleep(bench, 0.3)
        start, end = await inject(bench, 0.5, kind="stuck", target="adc", channel=0)
        incl = bench.drivers["inclinometer"]
        (ev,) = of(bench.events, StuckValue, "alpha")
        assert -EPS <= ev.t_source - start <= incl.stuck_samples * PERIOD + EPS
        assert not [
            r for r in readings_of(bench, "inclinometer", "alpha", ev.t_source, end) if r.valid
        ]
        assert first(bench.events, Recovered, "alpha", after=ev.t_clock).t_source >= end - EPS
        assert {e.channel for e in bench.events} == {"alpha"}


async def test_noise_burst_at_the_first_implausible_sample(tmp_path) -> None:
    async with simulated_bench(tmp_path) as bench:
        await rig_sleep(bench, 0.3)
        start, end = await inject(bench, 0.3, kind="noise", target="adc", channel=1, magnitude=0.1)
        incl = bench.drivers["inclinometer"]
        ev = first(bench.events, NoiseBurst, "beta")
        calm = readings_of(bench, "inclinometer", "beta", hi=start)[-1].value
        burst = readings_of(bench, "inclinometer", "beta", start - EPS, end)
        implausible = next(r for r in burst if abs(r.value - calm) > incl.max_step)
        assert ev.t_source == implausible.t_source
        assert ev.t_source - start <= 5 * PERIOD + EPS  # each sample is implausible at p = 0.93
        assert not [r for r in burst if r.valid and r.t_source >= ev.t_source]
        assert {e.channel for e in bench.events} == {"beta"}


async def test_adc_over_range_is_never_valid(tmp_path) -> None:
    """alpha driven 0.6 rad past its true angle: the sine law puts it beyond the ADC's +/-5 V."""
    async with simulated_bench(tmp_path) as bench:
        await rig_sleep(bench, 0.3)
        start, end = await inject(bench, 0.2, kind="offset", target="adc", channel=0, magnitude=0.6)
        for ch in ("alpha", "beta"):  # the board's over-range flag covers the frame
            (ev,) = of(bench.events, DeviceFault, ch)
            assert "over-range" in ev.detail
            assert -EPS <= ev.t_source - start <= PERIOD + EPS
            during = readings_of(bench, "inclinometer", ch, start + EPS, end - EPS)
            assert len(during) > 150 and not [r for r in during if r.valid]
            assert first(bench.events, Recovered, ch, after=ev.t_clock) is not None
        alpha = readings_of(bench, "inclinometer", "alpha", start + EPS, end - EPS)
        assert all(r.raw == 2**15 - 1 for r in alpha)  # the code clipped at the top
        assert {e.driver for e in bench.events} == {"inclinometer"}


async def test_serial_lvdt_beyond_its_range_is_never_valid(tmp_path) -> None:
    """The panel meter reads 29 mm short, beyond the LVDT's +/-12.7 mm. (A serial line carries no
    timestamps, so the faulty lines are told by their value, not by their time.)"""
    async with simulated_bench(tmp_path) as bench:
        await rig_sleep(bench, 0.3)
        await inject(bench, 0.3, kind="offset", target="meter", magnitude=-0.029)
        (ev,) = of(bench.events, DeviceFault, "lvdt")
        beyond = [r for r in bench.readings["lvdt"] if abs(r.value) > 0.0127]
        assert len(beyond) >= 10 and not [r for r in beyond if r.valid]
        assert ev.t_clock == beyond[0].t_clock and "beyond its range" in ev.detail
        assert first(bench.events, Recovered, "lvdt", after=ev.t_clock) is not None
        assert {e.channel for e in bench.events} == {"lvdt"}


async def test_analog_lvdt_beyond_its_range_is_never_valid(tmp_path) -> None:
    """The meter's analog output driven 29 mm short: the ADC clips, the sample is a fault."""
    async with simulated_bench(tmp_path) as bench:
        await rig_sleep(bench, 0.3)
        start, end = await inject(
            bench, 0.2, kind="offset", target="adc", channel=2, magnitude=-0.029
        )
        (ev,) = of(bench.events, DeviceFault, "lvdt_analog")
        assert -EPS <= ev.t_source - start <= PERIOD + EPS
        during = readings_of(bench, "lvdt_analog", "lvdt_analog", start + EPS, end - EPS)
        assert len(during) > 150 and not [r for r in during if r.valid]
        assert first(bench.events, Recovered, "lvdt_analog", after=ev.t_clock) is not None
        assert {e.channel for e in bench.events} == {"lvdt_analog"}


@pytest.mark.parametrize("kind", ["garble", "partial"])
async def test_broken_meter_lines_are_told_apart(tmp_path, kind) -> None:
    async with simulated_bench(tmp_path) as bench:
        await rig_sleep(bench, 0.3)
        await inject(bench, 0.4, kind=kind, target="meter", probability=0.5)
        meter = bench.drivers["lvdt"]
        read = meter_lines_read(bench)
        h = meter.health()["lvdt"]
        broken = read["garbled" if kind == "garble" else "partial"]
        assert broken >= 5 and h["parse_errors"] == broken
        assert h["partial_lines"] == (broken if kind == "partial" else 0)
        # every whole line is read, also one that follows a partial line on the same line
        assert h["samples"] == read["ok"] and bench.meter.lines_dropped == 0
        errors = of(bench.events, ParseError, "lvdt")
        assert len(errors) == broken and all(e.partial == (kind == "partial") for e in errors)
        assert {type(e) for e in bench.events} == {ParseError}


async def test_panel_meter_disconnect_and_return(tmp_path) -> None:
    async with simulated_bench(tmp_path) as bench:
        await rig_sleep(bench, 0.3)
        meter, rig = bench.drivers["lvdt"], bench.rig
        seen_at: list[float] = []  # rig time when the driver learnt of it
        down = meter.on_transport_down

        def record(detail: str, t_clock: float, t_host: float) -> None:
            seen_at.append(rig.t)
            down(detail, t_clock, t_host)

        meter.on_transport_down = record
        await inject(bench, 0.4, kind="disconnect", target="meter")
        ev = first(bench.events, TransportDown, "lvdt")
        # before the meter's next line was due (in rig time: a host stall stalls the rig too)
        assert ev is not None and 0 <= seen_at[0] - rig.meter_closed_t < METER_PERIOD
        back = first(bench.events, Recovered, "lvdt", after=ev.t_clock)
        assert back is not None and back.previous == "disconnected"
        during = [r for r in bench.readings["lvdt"] if ev.t_clock < r.t_clock < back.t_clock]
        assert not during, during[:2]
        assert {e.driver for e in bench.events} == {"lvdt"}


async def test_servo_fault_latches_until_cleared(tmp_path) -> None:
    async with simulated_bench(tmp_path) as bench:
        await rig_sleep(bench, 0.3)
        start, _ = await inject(bench, 0.1, kind="servo", target="servo", channel=2)
        (ev,) = of(bench.events, DeviceFault, "axis3")
        assert -EPS <= ev.t_source - start <= SERVO_PERIOD + EPS
        servo = bench.drivers["servo"]
        assert servo.faults() == ["axis3"] and not servo.in_position()
        servo.command([a.target for a in bench.rig.axes], clear_fault=True)
        end = bench.rig.t + 1.0
        while servo.faults():
            assert bench.rig.t < end, "the fault was not cleared"
            await asyncio.sleep(0.005)
        assert {e.channel for e in bench.events} == {"axis3"}


# -- clock and configuration ------------------------------------------------------------------


async def test_clock_speed_factor_runs_the_rig_faster(tmp_path) -> None:
    """At speed 3 the clock runs three times as fast as the host's, and the streams keep their
    rates per second of clock time (counted in source time)."""
    import time

    from drivers.clock import ScaledClock
    from sim_devices.rig import Rates

    fast = ScaledClock(3.0)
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
        await rig_sleep(bench, 0.4)  # past the start-up
        servo, sliders = bench.drivers["servo"], bench.drivers["sliders"]
        t_host, t_clock = time.monotonic(), fast.now()
        before = servo.health()["axis1"], sliders.health()["slider1"]
        await asyncio.sleep(1.0)
        host_s, clock_s = time.monotonic() - t_host, fast.now() - t_clock
        assert clock_s == pytest.approx(3 * host_s, rel=0.01)
        after = servo.health()["axis1"], sliders.health()["slider1"]
        for b, a, hz in zip(before, after, (50, 250), strict=True):
            span = a["t_last"] - b["t_last"]
            assert abs(a["samples"] - b["samples"] - hz * span) <= 1.0 + 1e-6, (a, b, hz)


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
