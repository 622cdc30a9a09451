"""Taps: the raw traffic of every transport reaches listeners with host timestamps; a failing
listener is removed and reported, the transport goes on."""

from __future__ import annotations

import asyncio
import logging

import pytest

from tests.simrig import simulated_bench

pytestmark = pytest.mark.slow


async def test_raw_traffic_reaches_taps(tmp_path, caplog) -> None:
    async with simulated_bench(tmp_path) as bench:
        host_bus, serial_port = bench.transports[1], bench.transports[2]
        can_records, serial_records = [], []
        host_bus.taps.add(can_records.append)

        def broken(record) -> None:
            raise RuntimeError("disk full")

        host_bus.taps.add(broken)
        serial_port.taps.add(serial_records.append)
        with caplog.at_level(logging.ERROR):
            await asyncio.sleep(0.5)
            bench.drivers["servo"].command([a.target for a in bench.rig.axes])
            await asyncio.sleep(0.1)
        assert "failed and was removed" in caplog.text
        rx = [r for r in can_records if r.direction == "rx"]
        tx = [r for r in can_records if r.direction == "tx"]
        assert len(rx) > 3000 and len(tx) == 6
        assert {r.can_id for r in tx} == set(range(0x200, 0x206))
        assert all(r.kind == "can" and r.t_host > 1e9 for r in rx[:10])
        assert {r.can_id for r in rx} >= {0x100, 0x105, 0x110, 0x120, 0x210}
        data = b"".join(r.data for r in serial_records)
        assert serial_records and all(r.kind == "serial" for r in serial_records)
        assert data.count(b"\r\n") >= 20
        # the transport keeps going after the broken listener was removed
        n = len(can_records)
        await asyncio.sleep(0.2)
        assert len(can_records) > n + 1000
        assert bench.drivers["sliders"].latest("slider1").valid
