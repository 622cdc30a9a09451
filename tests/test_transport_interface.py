"""One transport interface (`drivers.transport.Transport`) for a CAN bus, a serial line and their
recorded replays: every one matches the protocol, takes any number of subscribers, reports its
health in the same terms, and readings carry their unit.
"""

from __future__ import annotations

import asyncio
import os
import tty

import can
import numpy as np
import pytest

from drivers.can_transport import CanTransport
from drivers.clock import ScaledClock
from drivers.replay_transport import Recorded, ReplayCan, ReplaySerial
from drivers.serial_transport import SerialTransport
from drivers.transport import Transport


class Frames:
    def __init__(self) -> None:
        self.got: list[tuple[int, bytes, float]] = []

    def on_frame(self, msg: can.Message, t_clock: float, t_host: float) -> None:
        self.got.append((msg.arbitration_id, bytes(msg.data), t_clock))

    def on_transport_down(self, detail: str, t_clock: float, t_host: float) -> None:
        pass


class Bytes:
    def __init__(self) -> None:
        self.got = b""

    def on_bytes(self, data: bytes, t_clock: float, t_host: float) -> None:
        self.got += data

    def on_transport_down(self, detail: str, t_clock: float, t_host: float) -> None:
        pass

    def on_transport_up(self, t_clock: float, t_host: float) -> None:
        pass


def recorded_frames() -> Recorded:
    return Recorded(
        t_clock=np.array([0.01, 0.01, 0.02]),
        t_host=np.array([100.0, 100.0, 100.01]),
        data=[b"\x01", b"\x02", b"\x03"],
        ids=np.array([0x10, 0x11, 0x10]),
        stamps=np.array([0.0, 0.0, 0.0]),
        extended=np.zeros(3, dtype=bool),
    )


def test_every_transport_matches_the_one_protocol(tmp_path) -> None:
    clock = ScaledClock()
    transports = [
        CanTransport("can", {"interface": "virtual", "channel": "iface-test"}, clock),
        SerialTransport("lvdt", str(tmp_path / "tty"), clock),
        ReplayCan("can", recorded_frames(), clock),
        ReplaySerial("lvdt", Recorded(np.zeros(0), np.zeros(0), []), clock),
    ]
    for t in transports:
        assert isinstance(t, Transport), type(t).__name__
        h = t.health()
        assert set(h) == {"kind", "endpoint", "connected", "rx", "tx", "last_rx", "error"}
        assert h["kind"] == t.kind


async def test_a_can_bus_hands_each_frame_to_every_subscriber_of_its_id() -> None:
    clock = ScaledClock()
    bus = CanTransport("can", {"interface": "virtual", "channel": "iface-fanout"}, clock)
    peer = can.Bus(interface="virtual", channel="iface-fanout")
    a, b, everything = Frames(), Frames(), Frames()
    bus.subscribe([0x10], a)
    bus.subscribe([0x10, 0x11], b)
    bus.subscribe(None, everything)
    await bus.open()
    try:
        for i, cid in enumerate([0x10, 0x11, 0x12]):
            peer.send(can.Message(arbitration_id=cid, data=[i], is_extended_id=False))
        for _ in range(200):
            if len(everything.got) == 3:
                break
            await asyncio.sleep(0.005)
    finally:
        await bus.close()
        peer.shutdown()
    assert [g[0] for g in a.got] == [0x10]
    assert [g[0] for g in b.got] == [0x10, 0x11]
    assert [g[0] for g in everything.got] == [0x10, 0x11, 0x12]
    assert bus.health()["rx"] == 3


async def test_a_serial_line_hands_every_chunk_to_every_subscriber() -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    port = os.ttyname(slave)
    line = SerialTransport("lvdt", port, ScaledClock())
    first, second = Bytes(), Bytes()
    line.subscribe(None, first)
    line.subscribe(None, second)  # a second subscriber no longer replaces the first
    with pytest.raises(ValueError, match="no message ids"):
        line.subscribe([1], Bytes())
    await line.open()
    try:
        os.write(master, b"+01.2345\r\n")
        for _ in range(200):
            if len(first.got) >= 10:
                break
            await asyncio.sleep(0.005)
        line.send(b"Z\r")
        assert os.read(master, 16) == b"Z\r"
    finally:
        await line.close()
        os.close(master)
        os.close(slave)
    assert first.got == second.got == b"+01.2345\r\n"
    h = line.health()
    assert (h["rx"], h["tx"]) == (10, 2)


async def test_a_replay_delivers_its_records_at_their_times_and_keeps_what_is_sent() -> None:
    clock = ScaledClock(10.0)
    bus = ReplayCan("can", recorded_frames(), clock)
    bus.begin = asyncio.Event()
    a = Frames()
    bus.subscribe([0x10], a)
    await bus.open()
    bus.begin.set()
    await asyncio.wait_for(bus.done.wait(), 5.0)
    bus.send(can.Message(arbitration_id=0x20, data=[9], is_extended_id=False))
    await bus.close()
    # the recorded clock times, whatever the delivery's own lateness
    assert a.got == [(0x10, b"\x01", 0.01), (0x10, b"\x03", 0.02)]
    assert len(bus.lateness) == 2 and min(bus.lateness) >= 0.0
    assert [m.arbitration_id for _, m in bus.sent] == [0x20]
    assert bus.health()["rx"] == 3 and bus.health()["tx"] == 1


def test_readings_carry_their_unit(tmp_path) -> None:
    import json
    from pathlib import Path

    from tests.test_run import daq

    rig = Path(__file__).resolve().parent.parent / "examples" / "sim-rig.toml"
    r = daq("probe", str(rig), "--json", "--seconds", "0.5", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    units = {c["channel"]: c["unit"] for c in json.loads(r.stdout)["channels"]}
    assert units["phi"] == units["alpha"] == units["beta"] == "rad"
    assert units["slider1"] == units["lvdt"] == units["axis1"] == "m"
