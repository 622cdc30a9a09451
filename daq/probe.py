"""`daq probe`: connect to a rig and show one converted reading per channel with its raw value,
rate and health - the first thing to run on a new rig.

Rates are counted in source time: the samples that arrived between two instants, divided by the
source-time span between the last sample before the first instant and the last sample before
the second (see `drivers.events`). A host that stalls and then receives a burst therefore does
not show a rate above the device's. A channel whose transport carries no timestamps (a serial
line) is timed by arrival.
"""

from __future__ import annotations

import math
from typing import Any

from calib import InputError
from daq.rig_runtime import connect
from daq.rigfile import Rig

SETTLE = 0.3  # clock seconds before measuring
MAX_SECONDS = 3600.0


def _rate(before: dict[str, Any], after: dict[str, Any]) -> float:
    """Samples per second of source time between two health snapshots of one channel."""
    n = after["samples"] - before["samples"]
    if n <= 0 or before["t_last"] is None or after["t_last"] is None:
        return 0.0
    span = after["t_last"] - before["t_last"]
    return n / span if span > 0 else 0.0


async def probe(
    rig: Rig, seconds: float = 1.0, endpoints: dict[str, Any] | None = None
) -> list[dict[str, Any]]:
    """Rows (device, channel, value, unit, raw, rate_hz, status, valid): the rate is counted over
    `seconds` of clock time after a short settling; `endpoints` connects to a running
    `daq sim serve` instead of the rig file's backend. `seconds` must be finite, > 0 and at
    most an hour (InputError naming --seconds otherwise)."""
    if not (isinstance(seconds, int | float) and math.isfinite(seconds)):
        raise InputError("--seconds", "", f"got {seconds}, expected a finite number of seconds")
    if not 0 < seconds <= MAX_SECONDS:
        raise InputError("--seconds", "", f"got {seconds:g}, expected > 0 and <= {MAX_SECONDS:g}")
    conn = await connect(rig, endpoints=endpoints)
    try:
        await conn.clock.sleep(SETTLE)  # streams start, queues drain
        before = {n: d.health() for n, d in conn.drivers.items()}
        skipped0 = conn.sim_skipped()
        await conn.clock.sleep(seconds)
        rows = []
        behind = conn.sim_skipped() - skipped0
        if behind > 0:  # the in-process simulator could not hold its clock: not healthy
            rows.append(
                {
                    "device": "sim",
                    "driver": "simulated rig",
                    "channel": "clock",
                    "value": behind,
                    "unit": "s",
                    "raw": None,
                    "rate_hz": 0.0,
                    "status": f"fell behind: {behind:.3f} s of clock time not simulated",
                    "valid": False,
                    "gaps": 0,
                    "parse_errors": 0,
                }
            )
        for dev_name, driver in conn.drivers.items():
            health = driver.health()
            for ch in driver.channels:
                rate = _rate(before[dev_name][ch], health[ch])
                r = driver.latest(ch)
                unit = getattr(driver, "unit", "")
                rows.append(
                    {
                        "device": dev_name,
                        "driver": conn.rig.spec.devices[dev_name].driver,
                        "channel": ch,
                        "value": None if r is None or not math.isfinite(r.value) else r.value,
                        "unit": unit,
                        "raw": None if r is None else r.raw,
                        "rate_hz": round(rate, 1),
                        "status": "no data"
                        if r is None
                        else (r.status if not r.valid else health[ch]["status"]),
                        "valid": bool(r is not None and r.valid),
                        "gaps": health[ch]["gaps"],
                        "parse_errors": health[ch]["parse_errors"],
                    }
                )
        return rows
    finally:
        await conn.close()
