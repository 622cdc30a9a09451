"""Test helpers: a simulated rig and the drivers of every device, connected in this process over
a python-can bus (virtual by default) and a real pty."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import itertools
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np

from calib import hexaslide
from drivers.can_transport import CanTransport
from drivers.clock import ScaledClock
from drivers.counter_board import rotary_encoder, slider_encoders
from drivers.inclinometer import Inclinometer
from drivers.lvdt_analog import LvdtAnalog
from drivers.panel_meter import PanelMeter
from drivers.serial_transport import SerialTransport
from drivers.servo_axes import ServoAxes
from sim_devices import ErrorModel, true_geometry
from sim_devices.pty_meter import PtyPort
from sim_devices.rig import BusPort, SimConfig, SimRig

_ids = itertools.count()

# host scheduling: frames queued while the event loop is busy are handled this much later at most
SLACK = 0.12
RATE_TOL = {"lvdt": 0.10}  # a 50 Hz line stream counted over 1.5 s moves by a line or two
# silence, in periods, before a 1 kHz channel counts as stale here: the bench runs rig, drivers
# and test in one event loop, which a loaded host can stall for a few tens of milliseconds
STALE_PERIODS = 50


@dataclasses.dataclass
class Bench:
    rig: SimRig
    clock: ScaledClock
    drivers: dict[str, Any]
    transports: list[Any]
    task: asyncio.Task[None]
    readings: dict[str, list[Any]]
    events: list[Any]


def signed(x: int, bits: int) -> int:
    return x - (1 << bits) if x >= 1 << (bits - 1) else x


def driver_set(
    bus: CanTransport, ser: SerialTransport, clock: ScaledClock, cfg: SimConfig
) -> dict[str, Any]:
    """Drivers whose zero offsets match the simulated counters' start values (a homing)."""
    b = cfg.boards
    enc0 = signed(b.encoder_start_counts, b.encoder_bits)
    rot0 = signed(b.rotary_start_counts, b.rotary_bits)
    return {
        "sliders": slider_encoders(
            "sliders",
            bus,
            clock,
            counter_bits=b.encoder_bits,
            stale_periods=STALE_PERIODS,
            offsets_m=[-enc0 * b.metres_per_count] * 6,
        ),
        "rotary": rotary_encoder(
            "rotary",
            bus,
            clock,
            counter_bits=b.rotary_bits,
            stale_periods=STALE_PERIODS,
            offset_rad=-rot0 * b.rad_per_count,
        ),
        "inclinometer": Inclinometer("inclinometer", bus, clock, stale_periods=STALE_PERIODS),
        "lvdt": PanelMeter("lvdt", ser, clock),
        "servo": ServoAxes("servo", bus, clock),
        "lvdt_analog": LvdtAnalog("lvdt_analog", bus, clock, stale_periods=STALE_PERIODS),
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
    rig = SimRig(nominal, truth, cfg, clock)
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
    bench = Bench(rig, clock, drivers, [sim_bus, host_bus, ser], task, readings, events)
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


def rig_time_to_clock(bench: Bench, t_rig: float) -> float:
    """Clock time at which the rig's own time reads t_rig (they advance together)."""
    return bench.clock.now() - (bench.rig.t - t_rig)


async def measured_rates(drivers, clock, seconds: float) -> dict[tuple[str, str], float]:
    """Samples per clock second of every channel, counted over `seconds`."""
    n0 = {(n, ch): h["samples"] for n, d in drivers.items() for ch, h in d.health().items()}
    t0 = clock.now()
    await asyncio.sleep(seconds)
    span = clock.now() - t0
    return {
        (n, ch): (h["samples"] - n0[(n, ch)]) / span
        for n, d in drivers.items()
        for ch, h in d.health().items()
    }
