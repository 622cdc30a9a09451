"""Taps: the raw traffic of every transport reaches listeners with host timestamps; a failing
listener is removed and reported, the transport goes on. Counted in the rig's time, so a slow
host changes nothing here."""

from __future__ import annotations

import logging

import pytest

from tests.simrig import drained, rig_sleep, simulated_bench

pytestmark = pytest.mark.slow


async def test_raw_traffic_reaches_taps(tmp_path, caplog) -> None:
    async with simulated_bench(tmp_path) as bench:
        host_bus, serial_port = bench.transports[1], bench.transports[2]
        can_records, serial_records = [], []
        rx0 = host_bus.frames_rx
        host_bus.taps.add(can_records.append)

        def broken(record) -> None:
            raise RuntimeError("disk full")

        host_bus.taps.add(broken)
        serial_port.taps.add(serial_records.append)
        with caplog.at_level(logging.ERROR):
            await rig_sleep(bench, 0.5)
            bench.drivers["servo"].command([a.target for a in bench.rig.axes])
            await rig_sleep(bench, 0.1)
            await drained(bench)
        assert "failed and was removed" in caplog.text
        rx = [r for r in can_records if r.direction == "rx"]
        tx = [r for r in can_records if r.direction == "tx"]
        assert len(rx) == host_bus.frames_rx - rx0 > 4000  # every frame, 0.6 s of 8.6 kHz
        assert len(tx) == 6 and {r.can_id for r in tx} == set(range(0x200, 0x206))
        assert all(r.kind == "can" and r.t_host > 1e9 for r in rx[:10])
        assert {r.can_id for r in rx} >= {0x100, 0x105, 0x110, 0x120, 0x210}
        data = b"".join(r.data for r in serial_records)
        assert serial_records and all(r.kind == "serial" for r in serial_records)
        assert data.count(b"\r\n") >= 25  # 50 lines a second
        # the transport keeps going after the broken listener was removed
        n, f = len(can_records), host_bus.frames_rx
        await rig_sleep(bench, 0.2)
        await drained(bench)
        assert len(can_records) - n == host_bus.frames_rx - f > 1500
        assert bench.drivers["sliders"].latest("slider1").valid
