"""Benchmark of the transports in real time: the simulated rig at speed 1 (examples/rig.toml, every
board at 1 kHz) into the drivers, against the bare python-can receive loop on the same transport.

Two back-ends (`--backends`), each measured twice, `--seconds` (60) each, after one second for the
streams to start:

- `sim`: the simulator in this process on a python-can virtual bus (in-process only);
- `sim-process`: the simulator in a child (`daq sim serve`), its frames through the socketcand hub
  on 127.0.0.1 into python-can's socketcand client, the panel meter on a pty.

The project's pass opens the rig as `daq run` does (`daq.rig_runtime.connect`: transports and
drivers) and subscribes one more handler to every frame; the baseline's pass starts the same
simulator the same way and receives its frames with python-can alone: a `can.Bus` on the same
channel (virtual) or hub (socketcand) and python-can's own `can.Notifier(bus, [listener],
loop=loop)`, which calls the listener on the event loop. Both passes measure in the same code
(`Probe.record`), called on the loop, the place a driver handles a frame: latency, the host's
wall time at that call minus the frame's source stamp (the simulator's send time); sample-period
jitter, per stream the receipt interval on the loop minus the stream's sample period (the median
interval of its source stamps); frames lost, gaps
in each stream's sequence number SEQ (decoded with the DBC); the event loop's lag (the project's
monitor, `daq.loop_lag.LagMonitor`, a 5 ms sleeper, in both passes); and the CPU share of this
process (getrusage) over the pass. What this does not include: the runtime's tasks and the
recorder (benchmarks/campaign.py measures `daq run` itself).

Run: python benchmarks/transport.py [--seconds 60] [--backends sim,sim-process] [--json OUT]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import can
import numpy as np
from figures import Figures, add_json_argument, finish, load_text

from daq.loop_lag import LagMonitor
from daq.rig_runtime import connect, rig_clock
from daq.rigfile import load_rig
from drivers.dbc import load_database
from drivers.events import SequenceGap

ROOT = Path(__file__).resolve().parent.parent
RIG = ROOT / "examples" / "rig.toml"
GOAL_LAG_P99_MS = 1.0


def seq_fields() -> dict[int, tuple[int, int]]:
    """Per CAN id with a SEQ signal in the DBC: (start bit, length), little-endian."""
    out = {}
    for msg in load_database().messages:
        for sig in msg.signals:
            if sig.name == "SEQ":
                out[msg.frame_id] = (sig.start, sig.length)
    return out


class Probe:
    """What both passes measure, at the call on the event loop that receives a frame."""

    def __init__(self) -> None:
        self.fields = seq_fields()
        self.active = False
        self.latency: list[float] = []
        self.t_rx: dict[int, list[float]] = {}
        self.t_src: dict[int, list[float]] = {}
        self.last_seq: dict[int, int] = {}
        self.lost = 0
        self.frames = 0

    def record(self, msg: can.Message) -> None:
        t_wall, t_mono = time.time(), time.monotonic()
        if not self.active:
            return
        self.frames += 1
        if msg.timestamp:
            self.latency.append(t_wall - msg.timestamp)
        fid = msg.arbitration_id
        self.t_rx.setdefault(fid, []).append(t_mono)
        self.t_src.setdefault(fid, []).append(msg.timestamp or math.nan)
        f = self.fields.get(fid)
        if f is not None:
            start, length = f
            seq = (int.from_bytes(bytes(msg.data).ljust(8, b"\0"), "little") >> start) & (
                (1 << length) - 1
            )
            prev = self.last_seq.get(fid)
            if prev is not None:
                step = (seq - prev) % (1 << length)
                if step > 1:
                    self.lost += step - 1
            self.last_seq[fid] = seq

    # the project's FrameHandler interface
    def on_frame(self, msg: can.Message, t_clock: float, t_host: float) -> None:
        self.record(msg)

    def on_transport_down(self, detail: str, t_clock: float, t_host: float) -> None:
        print(f"transport down: {detail}")

    def jitter(self) -> np.ndarray:
        """|receipt interval - sample period| of every stream sampled at about 1 kHz (the
        boards), the period being the median interval of the frames' source stamps (frames that
        reach the loop in one batch have receipt intervals near 0, which counts as jitter)."""
        out = []
        for fid, ts in self.t_rx.items():
            if len(ts) < 100:
                continue
            src = np.diff(np.asarray(self.t_src[fid]))
            src = src[np.isfinite(src)]
            period = float(np.median(src)) if src.size else math.nan
            if 0.5e-3 < period < 2e-3:
                out.append(np.abs(np.diff(np.asarray(ts)) - period))
        return np.concatenate(out) if out else np.array([])


class BareListener(can.Listener):
    def __init__(self, probe: Probe) -> None:
        self.probe = probe

    def on_message_received(self, msg: can.Message) -> None:
        self.probe.record(msg)

    def on_error(self, exc: Exception) -> None:
        print(f"python-can reader failed: {exc}")


def cpu_self() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def proc_cpu(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


async def measure(probe: Probe, seconds: float, child_pid: int | None = None) -> dict[str, Any]:
    """One second for the streams to start, then `seconds` of measurement."""
    await asyncio.sleep(1.0)
    mon = LagMonitor()
    mon.start()
    probe.active = True
    load0 = load_text()
    c0, t0 = cpu_self(), time.monotonic()
    k0 = proc_cpu(child_pid) if child_pid else None
    await asyncio.sleep(seconds)
    probe.active = False
    wall, cpu = time.monotonic() - t0, cpu_self() - c0
    k1 = proc_cpu(child_pid) if child_pid else None
    mon.stop()
    lag = mon.summary()
    lat = np.asarray(probe.latency) * 1e3
    jit = probe.jitter() * 1e3

    def pct(a: np.ndarray, q: float) -> float | None:
        return float(np.percentile(a, q)) if a.size else None

    return {
        "wall": wall,
        "frames": probe.frames,
        "rate": probe.frames / wall,
        "lost": probe.lost,
        "lat": [pct(lat, 50), pct(lat, 99), float(lat.max()) if lat.size else None],
        "jit": [pct(jit, 50), pct(jit, 99), float(jit.max()) if jit.size else None],
        "lag": [lag.get("p50_s"), lag.get("p99_s"), lag.get("max_s")],
        "cpu_share": 100 * cpu / wall,
        "child_cpu_share": None if k0 is None or k1 is None else 100 * (k1 - k0) / wall,
        "load": f"{load0} at the start, {load_text()} at the end",
    }


def the_rig(backend: str) -> Any:
    rig = load_rig(RIG)
    rig.spec = rig.spec.model_copy(update={"backend": backend})
    return rig


async def project_pass(backend: str, seconds: float) -> dict[str, Any]:
    conn = await connect(the_rig(backend))
    try:
        probe = Probe()
        conn.transports["can"].subscribe(None, probe)
        queues = [d.events() for d in conn.drivers.values()]
        r = await measure(probe, seconds, conn.child.pid if conn.child else None)
        gaps = 0
        for q in queues:
            while not q.empty():
                e = q.get_nowait()
                if isinstance(e, SequenceGap):
                    gaps += e.missed
        r["driver_gaps"] = gaps
        return r
    finally:
        await conn.close()


async def baseline_pass(backend: str, seconds: float) -> dict[str, Any]:
    rig = the_rig(backend)
    probe = Probe()
    loop = asyncio.get_running_loop()
    with tempfile.TemporaryDirectory(prefix="hexdaq-bench-") as work:
        sim = child = None
        if backend == "sim":
            from daq.simulated import InProcessSim

            sim = InProcessSim(rig, rig_clock(rig), Path(work))
            await sim.start()
            config = {"interface": "virtual", "channel": sim.channel}
        else:
            endpoints = Path(work) / "endpoints.json"
            child = subprocess.Popen(
                [sys.executable, "-m", "daq.cli", "sim", "serve", str(RIG)]
                + ["--endpoints", str(endpoints)],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            deadline = time.monotonic() + 30
            while not endpoints.exists() and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
            config = dict(json.loads(endpoints.read_text())["can"])
        bus = can.Bus(**config)
        notifier = can.Notifier(bus, [BareListener(probe)], loop=loop)
        try:
            return await measure(probe, seconds, child.pid if child else None)
        finally:
            notifier.stop()
            bus.shutdown()
            if sim is not None:
                await sim.stop()
            if child is not None:
                child.terminate()
                try:
                    child.wait(10)
                except subprocess.TimeoutExpired:
                    child.kill()
                    child.wait()


def report(figs: Figures, backend: str, ours: dict, base: dict, seconds: float) -> None:
    where = {
        "sim": "in-process virtual bus",
        "sim-process": "across processes (socketcand hub, pty)",
    }[backend]
    label = f"real time, {where}"
    how = (
        f"examples/rig.toml at speed 1 (boards at 1 kHz), {seconds:g} s per pass; ours: "
        "transports and drivers opened by daq.rig_runtime.connect, a handler on every frame; "
        "baseline: can.Bus + can.Notifier(loop=...) on the same transport; both measured on "
        "the event loop at the frame's receipt"
        + (
            "; 30 s instead of 60 s per pass to fit make bench in 10 minutes"
            if seconds < 60
            else ""
        )
    )
    bname = "bare python-can Notifier"

    def load(r: dict) -> str:
        return f"ours: {ours['load']}; baseline: {base['load']}" if r is None else r["load"]

    both = load(None)
    figs.add(
        f"{label}: CAN frames received per second",
        ours["rate"],
        "frames/s",
        baseline=base["rate"],
        baseline_name=bname,
        ratio=ours["rate"] / base["rate"] if base["rate"] else None,
        ratio_means="value / baseline",
        how=how,
        load=both,
    )
    figs.add(
        f"{label}: frames lost (SEQ gaps)",
        ours["lost"],
        "frames",
        goal=("==", 0),
        baseline=base["lost"],
        baseline_name=bname,
        ratio=None,
        how=how + f"; the drivers' own SequenceGap events counted {ours['driver_gaps']} missed",
        load=both,
    )
    for key, what in (
        ("lat", "latency source -> receipt on the loop"),
        ("jit", "sample-period jitter"),
    ):
        for i, q in enumerate(("p50", "p99", "max")):
            figs.add(
                f"{label}: {what}, {q}",
                ours[key][i],
                "ms",
                baseline=base[key][i],
                baseline_name=bname,
                how=how,
                load=both,
            )
    for i, q in enumerate(("p50", "p99", "max")):
        v = ours["lag"][i]
        b = base["lag"][i]
        figs.add(
            f"{label}: event-loop lag, {q}",
            None if v is None else 1e3 * v,
            "ms",
            goal=("<=", GOAL_LAG_P99_MS) if q == "p99" else None,
            baseline=None if b is None else 1e3 * b,
            baseline_name=bname,
            how=how + "; daq.loop_lag.LagMonitor (5 ms sleeper) on the same loop in both passes",
            load=both,
        )
    note = ""
    if ours["child_cpu_share"] is not None:
        note = (
            f"the simulator's process (daq sim serve) besides: {ours['child_cpu_share']:.0f} % "
            f"(baseline pass {base['child_cpu_share']:.0f} %)"
        )
    figs.add(
        f"{label}: CPU share of the receiving process",
        ours["cpu_share"],
        "% of one CPU",
        baseline=base["cpu_share"],
        baseline_name=bname,
        how=how
        + "; getrusage(RUSAGE_SELF) over the pass"
        + (
            "; the in-process simulator runs in this process in both passes"
            if backend == "sim"
            else ""
        ),
        note=note,
        load=both,
    )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--backends", default="sim,sim-process")
    add_json_argument(ap)
    args = ap.parse_args()
    figs = Figures("transport")
    for backend in [b for b in args.backends.split(",") if b]:
        ours = asyncio.run(project_pass(backend, args.seconds))
        base = asyncio.run(baseline_pass(backend, args.seconds))
        for who, r in (("ours", ours), ("python-can", base)):
            print(
                f"{backend:<12}{who:<11} {r['rate']:>8,.0f} frames/s, lost {r['lost']}, latency "
                f"p50/p99/max {r['lat']} ms, lag {r['lag']} s, CPU {r['cpu_share']:.0f} %; "
                f"{r['load']}"
            )
        report(figs, backend, ours, base, args.seconds)
    finish(figs, args.json)


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        main()
