"""`daq probe`: connect to a rig and show one converted reading per channel with its raw value,
rate and health - the first thing to run on a new rig."""

from __future__ import annotations

import math
from typing import Any

from daq.rig_runtime import connect
from daq.rigfile import Rig

SETTLE = 0.3  # clock seconds before measuring


async def probe(
    rig: Rig, seconds: float = 1.0, endpoints: dict[str, Any] | None = None
) -> list[dict[str, Any]]:
    """Rows (device, channel, value, unit, raw, rate_hz, status, valid): the rate is counted over
    `seconds` of clock time after a short settling; `endpoints` connects to a running
    `daq sim serve` instead of the rig file's backend."""
    conn = await connect(rig, endpoints=endpoints)
    try:
        await conn.clock.sleep(SETTLE)  # streams start, queues drain
        before = {n: d.health() for n, d in conn.drivers.items()}
        t0 = conn.clock.now()
        await conn.clock.sleep(seconds)
        span = conn.clock.now() - t0
        rows = []
        for dev_name, driver in conn.drivers.items():
            health = driver.health()
            for ch in driver.channels:
                rate = (health[ch]["samples"] - before[dev_name][ch]["samples"]) / span
                r = driver.latest(ch)
                unit = "rad" if ch in ("alpha", "beta", "phi") else "m"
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
