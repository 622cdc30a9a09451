"""Benchmark of the transports: the simulated rig in its own process (`daq sim serve`), its
frames through the socketcand hub on 127.0.0.1 into python-can's socketcand client and the
drivers, the panel meter through a pty.

Prints frames per second, per-channel rates, lost frames (sequence gaps), stale events, and the
latency of CAN frames from the hub's send (its timestamp in the frame) to the driver's receipt
(p50, p99, max). Goal: every channel at its rate (1 kHz for the boards) with no gap for 60 s.

Run: python benchmarks/transport.py [--seconds 60]
"""

from __future__ import annotations

import argparse
import asyncio
import time
from pathlib import Path

import numpy as np

from daq.rig_runtime import connect
from daq.rigfile import load_rig
from drivers.events import SequenceGap, Stale

ROOT = Path(__file__).resolve().parent.parent


class Latency:
    def __init__(self) -> None:
        self.values: list[float] = []

    def on_frame(self, msg, t_clock: float, t_host: float) -> None:
        self.values.append(t_host - msg.timestamp)

    def on_transport_down(self, detail: str, t_clock: float, t_host: float) -> None:
        print(f"transport down: {detail}")


async def run(seconds: float) -> None:
    rig = load_rig(ROOT / "examples" / "rig.toml")
    rig.spec = rig.spec.model_copy(update={"backend": "sim-process"})  # daq sim serve, a child
    conn = await connect(rig)
    try:
        drivers, bus = conn.drivers, conn.transports["can"]
        lat = Latency()
        bus.subscribe(None, lat)
        queues = [d.events() for d in drivers.values()]
        await asyncio.sleep(1.0)  # let the streams start
        lat.values.clear()
        rx0, t0 = bus.frames_rx, time.monotonic()
        samples0 = {
            (n, ch): h["samples"] for n, d in drivers.items() for ch, h in d.health().items()
        }
        for q in queues:
            while not q.empty():
                q.get_nowait()
        await asyncio.sleep(seconds)
        dt = time.monotonic() - t0
        events: list = []
        for q in queues:
            while not q.empty():
                events.append(q.get_nowait())
        frames = bus.frames_rx - rx0
        v = np.array(lat.values) * 1e3
        print(f"duration {dt:.1f} s; CAN frames received {frames} ({frames / dt:,.0f} frames/s)")
        p50, p99 = np.percentile(v, [50, 99])
        print(f"latency hub -> driver: p50 {p50:.3f} ms, p99 {p99:.3f} ms, max {v.max():.3f} ms")
        gaps = [e for e in events if isinstance(e, SequenceGap)]
        stale = [e for e in events if isinstance(e, Stale)]
        lost = sum(e.missed for e in gaps)
        print(f"sequence gaps {len(gaps)} (frames lost {lost}), stale events {len(stale)}")
        print(f"{'device':<14}{'channel':<10}{'rate Hz':>10}{'samples':>10}{'gaps':>6}")
        for n, d in drivers.items():
            for ch, h in d.health().items():
                k = h["samples"] - samples0[(n, ch)]
                print(f"{n:<14}{ch:<10}{k / dt:>10.1f}{k:>10}{h['gaps']:>6}")
    finally:
        await conn.close()


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seconds", type=float, default=60.0)
    asyncio.run(run(ap.parse_args().seconds))


if __name__ == "__main__":
    main()
