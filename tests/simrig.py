"""Test helpers: a simulated rig and the drivers of every device, connected in this process over
a python-can bus (virtual by default) and a real pty; checkpoints and rates in the rig's time.

The rig, the drivers and the test share one event loop. When the host is slow the rig falls
behind the clock and catches up in bursts, so what a test compares must not depend on when it
looks: `drained` waits until the drivers have received everything the rig has produced so far
and returns the rig time of that instant, and rates are samples per second of rig time between
two such checkpoints. Frames carry their tick's time, so a reading's `t_source` is the clock time
at which the rig produced it: latencies are measured against that, not against arrival.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import itertools
import math
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np

from calib import hexaslide
from drivers.can_transport import CanTransport
from drivers.clock import ScaledClock
from drivers.counter_board import rotary_encoder, slider_encoders
from drivers.events import Stale
from drivers.inclinometer import Inclinometer
from drivers.lvdt_analog import LvdtAnalog
from drivers.panel_meter import PanelMeter
from drivers.serial_transport import SerialTransport
from drivers.servo_axes import ServoAxes
from sim_devices import ErrorModel, true_geometry
from sim_devices.faults import Fault
from sim_devices.pty_meter import PtyPort
from sim_devices.rig import BusPort, SimConfig, SimRig

_ids = itertools.count()

# silence, in periods, before a 1 kHz channel counts as stale here (as in examples/rig.toml)
STALE_PERIODS = 20
# source times are rebuilt from wall-clock stamps: they agree with the rig's to a few us
EPS = 1e-4


@dataclasses.dataclass
class Bench:
    rig: SimRig
    clock: ScaledClock
    drivers: dict[str, Any]
    transports: list[Any]
    meter: PtyPort
    task: asyncio.Task[None]
    readings: dict[str, list[Any]]
    events: list[Any]

    @property
    def host_bus(self) -> CanTransport:
        return self.transports[1]


def signed(x: int, bits: int) -> int:
    return x - (1 << bits) if x >= 1 << (bits - 1) else x


def driver_set(
    bus: CanTransport,
    ser: SerialTransport,
    clock: ScaledClock,
    cfg: SimConfig,
    stale_periods: int = STALE_PERIODS,
) -> dict[str, Any]:
    """Drivers whose zero offsets match the simulated counters' start values (a homing); the
    1 kHz channels stale after `stale_periods` periods."""
    b = cfg.boards
    enc0 = signed(b.encoder_start_counts, b.encoder_bits)
    rot0 = signed(b.rotary_start_counts, b.rotary_bits)
    return {
        "sliders": slider_encoders(
            "sliders",
            bus,
            clock,
            counter_bits=b.encoder_bits,
            stale_periods=stale_periods,
            offsets_m=[-enc0 * b.metres_per_count] * 6,
        ),
        "rotary": rotary_encoder(
            "rotary",
            bus,
            clock,
            counter_bits=b.rotary_bits,
            stale_periods=stale_periods,
            offset_rad=-rot0 * b.rad_per_count,
        ),
        "inclinometer": Inclinometer("inclinometer", bus, clock, stale_periods=stale_periods),
        "lvdt": PanelMeter("lvdt", ser, clock),
        "servo": ServoAxes("servo", bus, clock),
        "lvdt_analog": LvdtAnalog("lvdt_analog", bus, clock, stale_periods=stale_periods),
    }


@contextlib.asynccontextmanager
async def simulated_bench(
    tmp_path: Path,
    config: SimConfig | None = None,
    bus_config: dict[str, Any] | None = None,
    clock: ScaledClock | None = None,
) -> AsyncIterator[Bench]:
    cfg = config or SimConfig()
    clock = clock or ScaledClock(1.0)
    nominal = hexaslide()
    truth = true_geometry(nominal, ErrorModel(), np.random.default_rng(cfg.seed))
    rig = SimRig(nominal, truth, cfg, clock, max_lag=math.inf)  # rig time never jumps here
    rig.keep_truth(round(10 * cfg.rates.tick_hz))
    bus_cfg = bus_config or {"interface": "virtual", "channel": f"test-{next(_ids)}"}
    sim_bus = CanTransport("sim", bus_cfg, clock)
    host_bus = CanTransport("host", bus_cfg, clock)
    await sim_bus.open()
    await host_bus.open()
    meter = PtyPort(tmp_path / "lvdt.pty")
    meter.open()
    task = asyncio.get_running_loop().create_task(rig.run(BusPort(sim_bus), meter))
    ser = SerialTransport("lvdt", str(tmp_path / "lvdt.pty"), clock, reconnect_period=0.05)
    await ser.open()
    drivers = driver_set(host_bus, ser, clock, cfg)
    readings: dict[str, list[Any]] = {name: [] for name in drivers}
    events: list[Any] = []
    pumps = []
    for name, d in drivers.items():
        await d.open()
        rq, eq = d.subscribe(), d.events()

        async def pump(q: asyncio.Queue[Any], sink: list[Any]) -> None:
            while True:
                sink.append(await q.get())

        loop = asyncio.get_running_loop()
        pumps += [loop.create_task(pump(rq, readings[name])), loop.create_task(pump(eq, events))]
    bench = Bench(rig, clock, drivers, [sim_bus, host_bus, ser], meter, task, readings, events)
    try:
        yield bench
    finally:
        for p in [*pumps, task]:
            p.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await p
        for d in drivers.values():
            await d.close()
        for t in bench.transports:
            await t.close()


async def drained(bench: Bench, timeout: float = 30.0) -> float:
    """Wait until the drivers have handled every frame the rig had produced when called, and
    every byte it has written to the meter's pty; the rig time of the call. (The rig and this
    coroutine share one loop, so that time and the frame count are read together.) Counts up to
    that time come from readings' source times (`samples_until`), since frames produced later
    may have arrived too."""
    rig, host, ser = bench.rig, bench.host_bus, bench.transports[2]
    t_rig, sent, unread = rig.t, rig.frames_sent, ser.bytes_rx + bench.meter.pending()
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while host.frames_rx < sent or (ser.bytes_rx < unread and bench.meter.connected):
        assert loop.time() < deadline, "the drivers did not catch up with the rig"
        await asyncio.sleep(0.001)
    await asyncio.sleep(0)  # the readings' pumps take what the drivers published
    await asyncio.sleep(0)
    return t_rig


def meter_lines_read(bench: Bench) -> collections.Counter[str]:
    """The meter lines (by kind: ok, garbled, partial) that the driver has read whole, now:
    those whose last byte is within what the serial transport has received, except a partial
    line that nothing has followed yet (the driver cannot know it was cut). Read no await
    before comparing with the driver's counters."""
    meter, ser = bench.meter, bench.transports[2]
    unseen = meter.bytes_written - meter.pending() - ser.bytes_rx  # before the client listened
    read = ser.bytes_rx + unseen
    lines = [kind for end, kind in bench.rig.meter_lines if end <= read]
    if lines and lines[-1] == "partial" and bench.rig.meter_lines[len(lines) - 1][0] == read:
        lines.pop()
    return collections.Counter(lines)


def truth_at(bench: Bench, r: Any) -> tuple[np.ndarray, float, tuple[float, float, float]]:
    """What the rig's sensors measured at the tick a (CAN) reading was taken: (sliders, phi,
    (L, alpha, beta))."""
    rig = bench.rig
    tick = round((r.t_source - rig._start) * rig.cfg.rates.tick_hz)
    assert rig.truth_log is not None and tick in rig.truth_log, (r, tick, rig.ticks)
    return rig.truth_log[tick]


def samples_until(bench: Bench, t_rig: float) -> dict[tuple[str, str], int]:
    """Readings of every CAN channel produced by the rig up to rig time `t_rig` (by their source
    time, which is the rig's tick time in clock time)."""
    limit = t_rig + bench.rig._start + EPS / 2
    out: dict[tuple[str, str], int] = {}
    for name, rs in bench.readings.items():
        if name == "lvdt":
            continue  # a serial line carries no source times
        for ch in bench.drivers[name].channels:
            out[(name, ch)] = 0
        for r in rs:
            if r.t_source <= limit:
                out[(name, r.channel)] += 1
    return out


async def rig_sleep(bench: Bench, seconds: float) -> None:
    """Sleep until the rig has simulated `seconds` more of its own time."""
    end = bench.rig.t + seconds
    while bench.rig.t < end:
        await asyncio.sleep(0.005)


def counts(bench: Bench) -> dict[tuple[str, str], int]:
    """Samples so far of every channel."""
    return {(n, ch): h["samples"] for n, d in bench.drivers.items() for ch, h in d.health().items()}


async def rig_rates(bench: Bench, seconds: float) -> tuple[dict[tuple[str, str], float], float]:
    """Samples per second of rig time of every CAN channel between two checkpoints `seconds` of
    rig time apart; and that span."""
    t0 = await drained(bench)
    await rig_sleep(bench, seconds)
    t1 = await drained(bench)
    n0, n1 = samples_until(bench, t0), samples_until(bench, t1)
    return {k: (n1[k] - n0[k]) / (t1 - t0) for k in n0}, t1 - t0


async def inject(bench: Bench, lasting: float, **fault: Any) -> tuple[float, float]:
    """Start a fault now (rig time) for `lasting` s; wait until it is over, 0.2 s more have
    passed and the drivers have everything. The fault's start and end in clock time."""
    rig = bench.rig
    f = Fault(start=rig.now(), duration=lasting, **fault)
    rig.inject(f)
    await rig_sleep(bench, rig.now() - rig.t + lasting + 0.2)
    await drained(bench)
    return f.start + rig._start, f.start + f.duration + rig._start


def assert_stale_in_time(ev: Stale, driver: Any, frame_gap: float = 1e-3) -> None:
    """A Stale event came after more than the stale limit of silence. Proven by a frame of the
    same bus (`t_source` set), it came with the first frame past the limit: frames on the
    bench's bus are at most `frame_gap` apart. (Seen by the watchdog on a quiet bus, its
    promptness depends on the host scheduling the reader; `test_drivers_base` checks the
    watchdog's schedule with a clock of its own.)"""
    limit = driver.stale_limit
    assert ev.until - ev.silent_since > limit, ev
    if ev.t_source is not None:
        assert ev.until == ev.t_source and ev.t_source - ev.silent_since <= limit + frame_gap + EPS
    else:
        assert ev.t_clock >= ev.until


async def measured_rates(drivers, clock, seconds: float) -> dict[tuple[str, str], float]:
    """Samples per second of source time of every channel over `seconds` of clock time: the
    samples that arrived, over the source-time span between the last sample before and the last
    sample at the end (for a serial line, source time is arrival time)."""
    before = {(n, ch): h for n, d in drivers.items() for ch, h in d.health().items()}
    await clock.sleep(seconds)
    out = {}
    for n, d in drivers.items():
        for ch, h in d.health().items():
            b = before[(n, ch)]
            out[(n, ch)] = (h["samples"] - b["samples"]) / (h["t_last"] - b["t_last"])
    return out
