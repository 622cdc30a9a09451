"""The drivers' shared checks on a clock of the test's own (time moves only when the test says):
the stale watchdog's schedule, host stalls, silence proven by later frames, channels that never
deliver, duplicated frames, full subscriber queues; and the conversions' range checks (panel
meter lines, the LVDT's analog output, the inclinometer's ADC)."""

from __future__ import annotations

import asyncio
import logging

import can
import pytest

from drivers.base import DriverBase
from drivers.can_transport import CanTransport
from drivers.dbc import load_database
from drivers.events import (
    DeviceFault,
    DuplicateFrame,
    ParseError,
    Recovered,
    SequenceGap,
    Stale,
)
from drivers.inclinometer import Inclinometer
from drivers.lvdt_analog import LvdtAnalog
from drivers.panel_meter import PanelMeter
from drivers.serial_transport import SerialTransport

PERIOD = 1e-3
LIMIT = 20 * PERIOD


class StepClock:
    """Time moves only by `advance`; a sleep waits until the time has come."""

    speed = 1.0

    def __init__(self) -> None:
        self.t = 0.0
        self._moved = asyncio.Event()

    def now(self) -> float:
        return self.t

    async def sleep(self, dt: float) -> None:
        end = self.t + dt
        while self.t < end - 1e-12:
            self._moved.clear()
            await self._moved.wait()

    async def advance(self, dt: float, step: float = PERIOD / 4) -> None:
        """Move time on by dt in small steps, letting sleepers run at each."""
        end = self.t + dt
        while self.t < end - 1e-12:
            self.t = min(end, self.t + step)
            self._moved.set()
            for _ in range(3):
                await asyncio.sleep(0)


class QuietBus:
    """What the watchdog asks of a transport: when it last received, until when it listened."""

    def __init__(self, clock: StepClock) -> None:
        self.clock = clock
        self.last_rx: float | None = None

    @property
    def heard(self) -> float:
        return self.clock.now()


def make(clock: StepClock, channels=("a", "b")) -> DriverBase:
    d = DriverBase("dev", channels, clock, period=PERIOD, stale_periods=20, unit="m")
    d.transport = QuietBus(clock)  # type: ignore[attr-defined]
    return d


def drain(q: asyncio.Queue) -> list:
    out = []
    while not q.empty():
        out.append(q.get_nowait())
    return out


async def test_quiet_bus_stale_by_the_watchdogs_schedule() -> None:
    clock = StepClock()
    d = make(clock)
    events = d.events()
    await d.open()
    for k in range(5):  # both channels deliver, then the bus falls quiet at t = 4 ms
        await clock.advance(PERIOD)
        for ch in d.channels:
            d._sample(ch, 0.0, k, clock.now(), 0.0, seq=k)
        d.transport.last_rx = clock.now()
    quiet_since = clock.now()
    await clock.advance(LIMIT + 3 * d.check_interval)
    stale = [e for e in drain(events) if isinstance(e, Stale)]
    assert {e.channel for e in stale} == {"a", "b"}
    for ev in stale:
        assert ev.t_source is None and ev.silent_since == quiet_since and ev.late < 1e-9
        assert LIMIT < ev.t_clock - ev.silent_since <= LIMIT + d.check_interval + 1e-9
    await d.close()


async def test_a_check_that_runs_late_counts_silence_afresh() -> None:
    """A host stall longer than half the limit is not a silent device; silence is counted
    again from the end of the stall, and then found on schedule."""
    clock = StepClock()
    d = make(clock, ("a",))
    events = d.events()
    await d.open()
    await clock.advance(PERIOD)
    d._sample("a", 0.0, 0, clock.now(), 0.0, seq=0)
    d.transport.last_rx = clock.now()
    clock.t += 3 * LIMIT  # the process was not running: no sleeper woke meanwhile
    await clock.advance(PERIOD)
    resumed = clock.now()
    assert not drain(events)  # no Stale from the stall itself
    await clock.advance(LIMIT + 2 * d.check_interval)
    (ev,) = drain(events)
    assert isinstance(ev, Stale) and resumed - PERIOD <= ev.silent_since <= resumed
    assert LIMIT < ev.t_clock - ev.silent_since <= LIMIT + d.check_interval + PERIOD
    await d.close()


async def test_a_channel_that_never_delivers_goes_stale() -> None:
    clock = StepClock()
    d = make(clock)
    events = d.events()
    await d.open()
    await clock.advance(LIMIT + 2 * d.check_interval)
    stale = drain(events)
    assert {e.channel for e in stale} == {"a", "b"} and all(isinstance(e, Stale) for e in stale)
    assert all(e.silent_since == 0.0 for e in stale)  # counted from the driver's start
    await d.close()


async def test_silence_proven_by_later_frames_in_source_time() -> None:
    """Channel a stops while b goes on: b's frames prove a silent, whatever the arrival times."""
    clock = StepClock()
    d = make(clock)
    events = d.events()
    await d.open()
    late_by = 0.5  # every frame arrives half a second after it was taken: the host lags
    for k in range(60):
        src = 10.0 + k * PERIOD
        chans = ("a", "b") if k < 10 else ("b",)
        for ch in chans:
            d._sample(ch, 0.0, k, src + late_by, 0.0, seq=k, t_source=src)
        d.next_deadline = d.evidence(src, src + late_by, 0.0)
    (ev,) = drain(events)
    assert isinstance(ev, Stale) and ev.channel == "a"
    assert ev.silent_since == pytest.approx(10.009) and ev.t_source == pytest.approx(10.030)
    assert LIMIT < ev.t_source - ev.silent_since <= LIMIT + PERIOD + 1e-9  # the first frame past
    d._sample("a", 0.0, 60, 11.0, 0.0, seq=60, t_source=10.5)
    gap, back = drain(events)
    assert isinstance(gap, SequenceGap) and gap.missed == 50
    assert isinstance(back, Recovered) and back.previous == "stale"
    await d.close()


def test_a_duplicated_frame_is_a_duplicate_not_a_gap() -> None:
    clock = StepClock()
    d = make(clock, ("a",))
    events = d.events()
    assert d._sample("a", 1.0, 1, 0.001, 0.0, seq=254) is not None
    assert d._sample("a", 1.0, 1, 0.002, 0.0, seq=254) is None  # the same frame again
    assert d._sample("a", 1.0, 1, 0.003, 0.0, seq=255) is not None
    assert d._sample("a", 1.0, 1, 0.004, 0.0, seq=1) is not None  # 0 was lost (wrapping)
    got = drain(events)
    assert [type(e) for e in got] == [DuplicateFrame, SequenceGap]
    assert got[0].seq == 254 and got[1].missed == 1
    h = d.health()["a"]
    assert (h["samples"], h["duplicates"], h["gaps"], h["missed"]) == (3, 1, 1, 1)


def test_full_queues_are_counted_and_reported_once(caplog) -> None:
    clock = StepClock()
    d = make(clock, ("a",))
    events, readings = d.events(maxsize=1), d.subscribe(maxsize=2)
    with caplog.at_level(logging.WARNING):
        for k in range(5):
            d._sample("a", 0.0, k, 0.001 * k, 0.0, seq=(k * 2) % 256)  # a gap at every frame
    h = d.health()["a"]
    assert readings.qsize() == 2 and h["dropped_readings"] == 3
    assert events.qsize() == 1 and h["dropped_events"] == 3  # 4 gaps, 1 queued
    assert len([r for r in caplog.records if "queue" in r.getMessage()]) == 2  # one per queue


# -- range checks of the conversions ---------------------------------------------------------


def meter() -> tuple[PanelMeter, asyncio.Queue]:
    clock = StepClock()
    m = PanelMeter("lvdt", SerialTransport("lvdt", "/nonexistent", clock), clock)
    m._synced = True
    return m, m.events()


def test_panel_meter_tells_partial_lines_from_garbled_ones() -> None:
    m, events = meter()
    for chunk in (b"+03.215\r\n", b"+03.2", b"+03.216\r\n", b"x#4!a%b\r\n", b"+\r\n"):
        m.on_bytes(chunk, 0.0, 0.0)
    h = m.health()["lvdt"]
    assert h["samples"] == 2 and h["parse_errors"] == 3 and h["partial_lines"] == 2
    errors = [e for e in drain(events) if isinstance(e, ParseError)]
    assert [e.partial for e in errors] == [True, False, True]
    assert m.latest("lvdt").value == pytest.approx(3.216e-3)


def test_panel_meter_reading_beyond_the_lvdts_range_is_never_valid() -> None:
    m, events = meter()
    m.on_bytes(b"+03.215\r\n-29.000\r\n", 0.0, 0.0)
    r = m.latest("lvdt")
    assert r.value == pytest.approx(-0.029) and not r.valid and r.status == "fault"
    (ev,) = [e for e in drain(events) if isinstance(e, DeviceFault)]
    assert "beyond its range of +/-12.7 mm" in ev.detail
    m.on_bytes(b"+12.700\r\n", 0.0, 0.0)  # the end of the range itself is a reading
    assert m.latest("lvdt").value == pytest.approx(0.0127)


def adc_frame(ch1: int = 0, ch2: int = 0, ch3: int = 0, seq: int = 0, over: int = 0) -> can.Message:
    spec = load_database().get_message_by_name("ADC_FRAME")
    sig = {"CH1": ch1, "CH2": ch2, "CH3": ch3, "SEQ": seq, "FAULT": 0, "OVERRANGE": over}
    return can.Message(arbitration_id=spec.frame_id, data=spec.encode(sig), is_extended_id=False)


def can_bus(clock: StepClock) -> CanTransport:
    return CanTransport("bus", {"interface": "virtual", "channel": "base-test"}, clock)


@pytest.mark.parametrize(
    ("volts", "valid"), [(0.0127 * 300, True), (0.0130 * 300, False), (-0.0130 * 300, False)]
)
def test_analog_lvdt_beyond_its_range_is_never_valid(volts: float, valid: bool) -> None:
    """With 300 V/m the ADC's +/-5 V reach 16.7 mm: the LVDT's 12.7 mm are what limits."""
    clock = StepClock()
    lv = LvdtAnalog("lv", can_bus(clock), clock, volts_per_m=300.0)
    lv.on_frame(adc_frame(ch3=round(volts / (10.0 / 2**16))), 0.0, 0.0)
    r = lv.latest("lvdt_analog")
    assert r.valid is valid and r.value == pytest.approx(volts / 300.0, abs=2e-6)


@pytest.mark.parametrize(
    ("codes", "over", "valid"),
    [
        ((1000, -1000), 0, (True, True)),
        ((32767, 0), 0, (False, True)),  # alpha's code at the top of the ADC's range
        ((-32768, 0), 0, (False, True)),
        ((1000, 1000), 1, (False, False)),  # the board flags an over-range: the whole frame
    ],
)
def test_inclinometer_adc_over_range_is_never_valid(codes, over, valid) -> None:
    clock = StepClock()
    inc = Inclinometer("inc", can_bus(clock), clock)
    events = inc.events()
    inc.on_frame(adc_frame(*codes, over=over), 0.0, 0.0)
    assert (inc.latest("alpha").valid, inc.latest("beta").valid) == valid
    faults = [e for e in drain(events) if isinstance(e, DeviceFault)]
    assert len(faults) == valid.count(False) and all("over-range" in e.detail for e in faults)
