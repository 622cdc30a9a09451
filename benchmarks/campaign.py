"""Benchmark of `daq run` end to end: drivers, runtime and recorder on the simulated rig.

Two parts (`--part stepped|realtime|both`), each `daq run` as a child process
(`python -m daq.cli run ...`), so that the figures are the product's:

1. stepped: a campaign of `--postures` (1,000) postures of examples/campaign.toml on the stepped
   clock (examples/sim-rig.toml, `speed = "max"`), optionally stopped by SIGINT `--stop-after`
   seconds after its first posture (what fits in the time there is; the rest is extrapolated at
   the measured rate, and the figures say so). Figures: postures per wall second (the slope of
   the progress lines' arrival times from the first tenth on), wall time (extrapolated when
   stopped), resident memory (VmRSS of the child at each progress line) after the first posture
   and at the end and its growth per posture (a least-squares slope), run-file bytes per posture
   (the slope of the file's size against the posture count) and `daq inspect` on the result.
2. realtime: the default campaign on examples/rig.toml (every board at 1 kHz, real time), for
   each back-end of `--backends` (`sim`: in process; `sim-process`: `daq sim serve`, the
   socketcand hub and a pty), stopped with SIGINT `--seconds` (60) after its run file appeared
   (exit status 130 expected). Prints frames lost (the simulator's own counters, the run file's
   `sim_counts`, against the rx rows of /raw/can/<transport> and the bytes of
   /raw/serial/<transport>; and gaps of every stream's sequence number SEQ, decoded with the
   DBC), the event loop's lag p50/p99/max (the product's opt-in monitor, HEXDAQ_LOOP_LAG,
   daq/loop_lag.py), against the same monitor on an idle loop of this process (the floor of
   this machine), the CPU share of the process, and how long the loop was held by the
   recorder's flushes (Recorder._flush; its fsync at each posture waits in the recorder's own
   thread on real time), its table and column writes (_Table.write, _Table._put: a column per
   turn of the loop between flushes) and the runtime's drain
   of raw records (CampaignRuntime._drain_once): both are timed in the child by wrapping them
   (two clock reads a call; `--no-trace` runs the plain command), and each of the monitor's
   largest lags is matched with the traced call that held the loop then.

No figure is asserted. The machine's load is printed with each part (os.getloadavg(), and the
share of the machine's CPUs that other processes used during the run, from /proc/stat).
`--json OUT` writes the figures (benchmarks/figures.py).

Run: python benchmarks/campaign.py [--part both] [--postures 1000] [--strategy optimal]
     [--no-identify] [--stop-after S] [--seconds 60] [--baseline-seconds 10]
     [--backends sim,sim-process] [--keep DIR] [--json OUT]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from figures import Figures, add_json_argument, finish, load_text

from daq.loop_lag import LagMonitor
from drivers.dbc import load_database

ROOT = Path(__file__).resolve().parent.parent
CAMPAIGN = ROOT / "examples" / "campaign.toml"
CLK_TCK = os.sysconf("SC_CLK_TCK")
SUMMARY = re.compile(
    r": (\d+) of (\d+) postures, (\d+) valid, (\d+) retried.*; ([\d.]+) s of rig time in ([\d.]+) s"
)
PROGRESS = re.compile(r"^posture (\d+) of (\d+):")
GOAL_RSS_KIB_PER_POSTURE = 1.0
GOAL_LAG_P99_MS = 1.0

# The child of the realtime part with --trace: the product's command, with two methods timed.
TRACED_CHILD = """
import atexit, json, os, sys, time
import daq.recorder, daq.runtime
calls = []
def timed(cls, name, label):
    orig = getattr(cls, name)
    def wrapper(self, *a, **k):
        t0, c0 = time.monotonic(), time.thread_time()
        try:
            return orig(self, *a, **k)
        finally:
            name = label + (" fsync" if k.get("fsync") else "")
            calls.append((name, t0, time.monotonic() - t0, time.thread_time() - c0))
    setattr(cls, name, wrapper)
timed(daq.recorder.Recorder, "_flush", "recorder flush")
timed(daq.recorder._Table, "write", "recorder table write")
timed(daq.recorder._Table, "_put", "recorder column write")
timed(daq.runtime.CampaignRuntime, "_drain_once", "runtime drain")
def dump():
    with open(os.environ["HEXDAQ_BENCH_TRACE"], "w") as f:
        json.dump(calls, f)
atexit.register(dump)
from daq.cli import main
sys.exit(main(sys.argv[1:]))
"""


# -- measuring a child process ------------------------------------------------------------------
def proc_sample(pid: int) -> dict[str, float]:
    """VmRSS and VmHWM (MiB) and CPU seconds (user + system, every thread) of a live process."""
    out: dict[str, float] = {"t": time.monotonic()}
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(("VmRSS:", "VmHWM:")):
                    out[line[:5]] = int(line.split()[1]) / 1024
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        out["cpu"] = (int(fields[11]) + int(fields[12])) / CLK_TCK
    except (OSError, IndexError, ValueError):
        pass
    return out


def thread_sched(pid: int) -> dict[str, dict[str, float]]:
    """Per thread group, the main thread (tid == pid, the event loop) and all others together:
    seconds on a CPU and seconds waiting for one while runnable (/proc/PID/task/TID/schedstat)."""
    out = {"main": {"run": 0.0, "wait": 0.0}, "other": {"run": 0.0, "wait": 0.0}}
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/schedstat") as f:
                run_ns, wait_ns = (int(x) for x in f.read().split()[:2])
            which = out["main" if int(tid) == pid else "other"]
            which["run"] += run_ns / 1e9
            which["wait"] += wait_ns / 1e9
    except (OSError, ValueError):
        pass
    return out


def machine_jiffies() -> tuple[int, int]:
    """(busy, total) jiffies of all CPUs since boot (/proc/stat)."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    idle = v[3] + v[4]  # idle + iowait
    return sum(v) - idle, sum(v)


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


class Child:
    """A child process whose stdout and stderr lines are read with their arrival times, and
    whose memory and CPU are sampled every `interval` seconds."""

    def __init__(self, cmd: list[str], cwd: Path, env: dict[str, str], interval: float = 1.0):
        self.cmd, self.interval = cmd, interval
        self.cpu0 = children_cpu()
        self.jiffies0 = machine_jiffies()
        self.load0 = os.getloadavg()
        self.t0 = time.monotonic()
        self.p = subprocess.Popen(
            cmd,
            cwd=cwd,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **env},
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.samples: list[dict[str, float]] = []
        self.marks: dict[str, dict[str, float]] = {}  # name -> a sample at that moment
        self.stdout: list[tuple[float, str]] = []
        self.stderr: list[tuple[float, str]] = []
        self.on_line: list[Any] = []
        self._done = threading.Event()
        self._threads = [
            threading.Thread(target=self._read, args=(self.p.stdout, self.stdout), daemon=True),
            threading.Thread(target=self._read, args=(self.p.stderr, self.stderr), daemon=True),
            threading.Thread(target=self._sample, daemon=True),
        ]
        for t in self._threads:
            t.start()

    def mark(self, name: str) -> dict[str, float]:
        s = proc_sample(self.p.pid)
        self.marks[name] = s
        return s

    def _read(self, stream: Any, lines: list[tuple[float, str]]) -> None:
        for line in stream:
            t = time.monotonic()
            lines.append((t, line.rstrip("\n")))
            for f in self.on_line:
                f(t, line.rstrip("\n"))

    def _sample(self) -> None:
        while not self._done.wait(self.interval):
            s = proc_sample(self.p.pid)
            if "cpu" in s:
                self.samples.append(s)

    def wait(self, timeout: float | None = None) -> int:
        rc = self.p.wait(timeout)
        self.t_exit = time.monotonic()
        self.cpu = children_cpu() - self.cpu0
        busy, total = machine_jiffies()
        self.machine_busy = (busy - self.jiffies0[0]) / max(total - self.jiffies0[1], 1)
        self.load1 = os.getloadavg()
        self._done.set()
        for t in self._threads:
            t.join(5)
        return rc

    @property
    def wall(self) -> float:
        return self.t_exit - self.t0

    def load_line(self) -> str:
        ncpu = os.cpu_count() or 1
        others = max(self.machine_busy - self.cpu / self.wall / ncpu, 0.0)
        return (
            f"machine: {ncpu} CPUs; load average (1, 5, 15 min) "
            f"{self.load0[0]:.2f} {self.load0[1]:.2f} {self.load0[2]:.2f} at the start, "
            f"{self.load1[0]:.2f} {self.load1[1]:.2f} {self.load1[2]:.2f} at the end; "
            f"all CPUs {100 * self.machine_busy:.0f} % busy during the run, of which other "
            f"processes {100 * others:.0f} % ({others * ncpu:.2f} CPUs)"
        )


def table(rows: list[tuple[str, str]]) -> None:
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"  {k:<{width}}  {v}")


def mib(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.1f} MiB"


def ms(x: float | None) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{1e3 * x:.3f} ms"


# -- part 1: the stepped clock ------------------------------------------------------------------
def stepped(args: argparse.Namespace, work: Path, figs: Figures) -> None:
    n = args.postures
    out = work / "stepped.h5"
    cmd = [
        sys.executable,
        "-m",
        "daq.cli",
        "run",
        str(CAMPAIGN),
        "--out",
        str(out),
        "--force",
        "--set",
        f"postures.count={n}",
        "--set",
        f"postures.strategy={args.strategy}",
    ]
    if not args.identify:
        cmd.append("--no-identify")
    stop = args.stop_after
    print(
        f"== part 1: {n} postures ({args.strategy}) on the stepped clock, examples/sim-rig.toml"
        + (f"; SIGINT {stop:g} s after the first posture" if stop else "")
    )
    print(
        "   "
        + " ".join(["python", *cmd[1:4], "examples/campaign.toml", "--out", out.name, *cmd[7:]])
    )
    child: Child
    found: dict[str, Any] = {}
    track: list[tuple[int, float, float, float]] = []  # posture, t, VmRSS MiB, file bytes

    def on_line(t: float, line: str) -> None:
        m = PROGRESS.match(line)
        if m:
            k = int(m.group(1))
            s = child.mark("first") if k == 1 else proc_sample(child.p.pid)
            size = out.stat().st_size if out.exists() else math.nan
            if "VmRSS" in s:
                track.append((k, t, s["VmRSS"], size))
            return
        m = SUMMARY.search(line)
        if m:
            found["summary"] = (t, m)
            child.mark("summary")

    child = Child(cmd, work, {})
    child.on_line.append(on_line)
    interrupted = False
    while child.p.poll() is None:
        time.sleep(0.05)
        first = child.marks.get("first")
        if stop and first and not interrupted and time.monotonic() - first["t"] >= stop:
            child.mark("sigint")
            child.p.send_signal(signal.SIGINT)
            interrupted = True
    rc = child.wait()
    print(child.load_line())
    load = child.load_line().removeprefix("machine: ")
    if rc not in ((130,) if interrupted else (0,)):
        print(f"daq run exited with status {rc}; its stderr ends with:")
        for _, line in child.stderr[-15:]:
            print("   ", line)
        figs.missing(f"long campaign ({n:,} postures, stepped clock)", f"daq run exited {rc}")
        return
    with h5py.File(out, "r") as f:
        p = f["postures"]
        done = int(p["valid"].shape[0])
        valid = int(np.count_nonzero(p["valid"][()]))
        t_clock = p["t_clock"][()] if "t_clock" in p else np.array([math.nan])
    size_final = out.stat().st_size
    inspect = []
    for _ in range(3):
        t0 = time.perf_counter()
        r = subprocess.run(
            [sys.executable, "-m", "daq.cli", "inspect", str(out)],
            cwd=work,
            capture_output=True,
            text=True,
        )
        inspect.append(time.perf_counter() - t0)
    k = np.array([x[0] for x in track], float)
    tt = np.array([x[1] for x in track])
    rss = np.array([x[2] for x in track])
    size = np.array([x[3] for x in track])
    steady = k >= max(0.1 * k.max(), 2) if k.size else k.astype(bool)

    def slope(y: np.ndarray) -> float:
        return float(np.polyfit(k[steady], y[steady], 1)[0]) if steady.sum() > 2 else math.nan

    rate = 1 / slope(tt)  # postures per wall second, from the first tenth to the end
    kib_per_posture = 1024 * slope(rss)
    bytes_per_posture = slope(size)
    first = child.marks["first"]
    end_t = child.marks["sigint"]["t"] if interrupted else tt[-1]
    run_wall = end_t - first["t"]
    what = (
        f"daq run examples/campaign.toml --set postures.count={n} --set postures.strategy="
        f"{args.strategy} --no-identify (examples/sim-rig.toml, rig.sim.speed = 'max'), a child "
        "process; progress lines read as they come, the child's VmRSS and the run file's size "
        "sampled at each"
    )
    partial = (
        f"; stopped by SIGINT {stop:g} s after the first posture (data kept, exit 130): {done:,} "
        f"of {n:,} postures measured, the rest extrapolated at the measured rate"
        if interrupted
        else ""
    )
    how = what + partial
    figs.add(
        f"long campaign: postures completed of {n:,}",
        done,
        "postures",
        how=how,
        load=load,
        note=f"{valid} valid; {t_clock[-1] - t_clock[0]:.0f} s of rig time",
    )
    figs.add(
        "long campaign: postures per wall second",
        rate,
        "postures/s",
        how=how + "; slope of the progress lines' arrival times from the first tenth on",
        load=load,
    )
    figs.add(
        f"long campaign: wall time for {n:,} postures" + (" (extrapolated)" if interrupted else ""),
        (first["t"] - child.t0) + n / rate if interrupted else child.wall,
        "s",
        how=how
        + (
            f"; start-up (imports, plan, connect) {first['t'] - child.t0:.1f} s measured, plus "
            f"{n:,} / postures per second"
            if interrupted
            else ""
        ),
        load=load,
        note=f"measured: {run_wall:.1f} s from the first posture to the end"
        + (", 10,000 postures do not fit in make bench's 10 minutes" if interrupted else ""),
    )
    figs.add(
        "long campaign: resident memory after the first posture",
        first.get("VmRSS"),
        "MiB",
        how=how,
        load=load,
    )
    figs.add(
        f"long campaign: resident memory at the end ({done:,} postures)",
        rss[-1] if rss.size else None,
        "MiB",
        how=how,
        load=load,
        note=f"peak {max(s.get('VmHWM', 0.0) for s in [*child.samples, first]):.0f} MiB",
    )
    figs.add(
        "long campaign: resident memory growth",
        kib_per_posture,
        "KiB/posture",
        goal=("<=", GOAL_RSS_KIB_PER_POSTURE),
        how=how + "; least-squares slope of VmRSS against the posture count from the first tenth "
        f"on; the goal 'flat' read as at most {GOAL_RSS_KIB_PER_POSTURE:g} KiB a posture "
        f"({GOAL_RSS_KIB_PER_POSTURE * 10000 / 1024:.0f} MiB over 10,000)",
        load=load,
        note=f"{kib_per_posture * n / 1024:.0f} MiB over {n:,} postures at this slope",
    )
    figs.add(
        "long campaign: run-file bytes per posture",
        bytes_per_posture,
        "B/posture",
        how=how + f"; slope of the file's size against the posture count; {size_final:,} bytes "
        f"in all at {done:,} postures (the plan of all {n:,} postures is written up front)",
        load=load,
    )
    figs.add(
        f"long campaign: daq inspect on the result ({done:,} postures)",
        min(inspect),
        "s",
        how="python -m daq.cli inspect RUN.h5, best wall of 3"
        + (f"; exit {r.returncode}" if r.returncode else ""),
        load=load_text(),
    )
    print(
        f"-- part 1: {done} postures, {rate:.2f} postures/s, RSS {first.get('VmRSS', 0):.0f} -> "
        f"{rss[-1] if rss.size else math.nan:.0f} MiB ({kib_per_posture:.1f} KiB/posture), "
        f"{bytes_per_posture:,.0f} B/posture, inspect {min(inspect):.2f} s"
    )


# -- part 2: real time, 1 kHz ---------------------------------------------------------------------
async def idle_loop_lag(seconds: float) -> dict[str, Any]:
    """The lag monitor on an idle loop of this process: the floor of this machine."""
    m = LagMonitor()
    m.start()
    await asyncio.sleep(seconds)
    m.stop()
    return m.summary()


def sequence_fields() -> dict[int, tuple[str, int, int]]:
    """Per CAN id the DBC gives a SEQ signal: (message name, start bit, length), little-endian."""
    out = {}
    for msg in load_database().messages:
        for sig in msg.signals:
            if sig.name == "SEQ":
                assert sig.byte_order == "little_endian"
                out[msg.frame_id] = (msg.name, sig.start, sig.length)
    return out


def sequence_gaps(ids: np.ndarray, data: np.ndarray, t: np.ndarray) -> dict[str, dict[str, Any]]:
    """Per stream: frames, frames missing by SEQ, repeats, and the largest time step (s)."""
    words = data.astype(np.uint64) << (np.arange(8, dtype=np.uint64) * np.uint64(8))
    word = np.bitwise_or.reduce(words, axis=1)
    out = {}
    for frame_id, (name, start, length) in sorted(sequence_fields().items()):
        sel = ids == frame_id
        if not np.any(sel):
            continue
        seq = ((word[sel] >> np.uint64(start)) & np.uint64((1 << length) - 1)).astype(np.int64)
        step = np.diff(seq) % (1 << length)
        out[name] = {
            "frames": int(sel.sum()),
            "missing": int(np.sum(np.where(step > 1, step - 1, 0))),
            "repeats": int(np.sum(step == 0)),
            "max_dt": float(np.max(np.diff(t[sel]))) if sel.sum() > 1 else math.nan,
        }
    return out


def check_decoding(ids: np.ndarray, data: np.ndarray, k: int = 50) -> None:
    """SEQ by bit arithmetic agrees with cantools' decoding on a few frames of every stream."""
    db = load_database()
    fields = sequence_fields()
    for frame_id in fields:
        rows = np.flatnonzero(ids == frame_id)[:k]
        msg = db.get_message_by_frame_id(frame_id)
        _, start, length = fields[frame_id]
        for r in rows:
            raw = bytes(data[r][: msg.length])
            word = int.from_bytes(bytes(data[r]), "little")
            assert msg.decode(raw)["SEQ"] == (word >> start) & ((1 << length) - 1)


def realtime(args: argparse.Namespace, work: Path, figs: Figures, backend: str = "sim") -> None:
    out, lag_path, trace_path = (
        work / f"realtime-{backend}.h5",
        work / f"lag-{backend}.json",
        work / f"trace-{backend}.json",
    )
    where = {"sim": "in-process simulator", "sim-process": "simulator across processes"}[backend]
    flabel = f"daq run in real time, {where}"
    print(
        f"== part 2 ({backend}): the default campaign on examples/rig.toml (1 kHz boards, "
        "real time), "
        f"SIGINT {args.seconds:g} s after the run file appears"
    )
    print(
        f"   floor: the same lag monitor on an idle loop of this process, "
        f"{args.baseline_seconds:g} s"
    )
    base = asyncio.run(idle_loop_lag(args.baseline_seconds))
    load_base = os.getloadavg()
    run_args = [
        "run",
        str(CAMPAIGN),
        "--set",
        "rig=rig.toml",
        "--out",
        str(out),
        "--force",
        "--no-identify",
        *(["--set", f"rig.backend={backend}"] if backend != "sim" else []),
    ]
    if args.trace:
        cmd = [sys.executable, "-c", TRACED_CHILD, *run_args]
    else:
        cmd = [sys.executable, "-m", "daq.cli", *run_args]
    env = {"HEXDAQ_LOOP_LAG": str(lag_path), "HEXDAQ_BENCH_TRACE": str(trace_path)}
    print(
        "   "
        + (
            "python -m daq.cli (with Recorder._flush, _Table.write, _Table._put and "
            "CampaignRuntime._drain_once timed) "
            if args.trace
            else "python -m daq.cli "
        )
        + " ".join(["run", "examples/campaign.toml", *run_args[2:]])
    )
    child = Child(cmd, work, env)
    while not out.exists() and child.p.poll() is None:
        time.sleep(0.05)
    t_file = time.monotonic()
    at_file = child.mark("file")
    sched_file = thread_sched(child.p.pid)
    deadline = t_file + args.seconds
    while child.p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    t_sigint = time.monotonic()
    at_sigint = child.mark("sigint")
    sched_sigint = thread_sched(child.p.pid)
    if child.p.poll() is None:
        child.p.send_signal(signal.SIGINT)
    try:
        rc = child.wait(timeout=120)
    except subprocess.TimeoutExpired:
        child.p.kill()
        rc = child.wait()
        print("daq run did not exit within 120 s of SIGINT: killed")
    print(child.load_line())
    print(
        f"   load average before the run (after the idle-loop floor): "
        f"{load_base[0]:.2f} {load_base[1]:.2f} {load_base[2]:.2f}"
    )
    warnings = [line for _, line in child.stderr if not PROGRESS.match(line)]
    progress = [line for _, line in child.stderr if PROGRESS.match(line)]
    if rc != 130:
        print(f"daq run exited with status {rc} (expected 130); its stderr ends with:")
        for line in warnings[-15:]:
            print("   ", line)
        if not out.exists():
            figs.missing(f"{flabel}: frames lost", f"daq run exited {rc}, no run file")
            return

    with h5py.File(out, "r") as f:
        counts = json.loads(f.attrs["sim_counts"])
        state = f.attrs["state"]
        p = f["postures"]
        done, valid = int(p["valid"].shape[0]), int(np.count_nonzero(p["valid"][()]))
        retried = int(np.count_nonzero(p["retries"][()]))
        ev_kinds = [k.decode() for k in f["events/kind"][()]]
        can = {
            name: {k: g[k][()] for k in ("t_clock", "id", "flags", "data")}
            for name, g in f["raw/can"].items()
        }
        serial = {name: g["length"][()] for name, g in f["raw/serial"].items()}
    start, end = counts.get("start", {}), counts.get("end", {})
    sent = end.get("frames_sent", 0) - start.get("frames_sent", 0)
    cmds = end.get("commands_received", 0) - start.get("commands_received", 0)
    meter = end.get("meter_bytes", 0) - start.get("meter_bytes", 0)
    rx_rows = tx_rows = 0
    streams: dict[str, dict[str, Any]] = {}
    span = 0.0
    for c in can.values():
        rx = (c["flags"] & 2) == 0  # bit 1: sent by the runtime
        rx_rows += int(rx.sum())
        tx_rows += int((~rx).sum())
        check_decoding(c["id"][rx], c["data"][rx])
        streams.update(sequence_gaps(c["id"][rx], c["data"][rx], c["t_clock"][rx]))
        if rx.any():
            span = max(span, float(c["t_clock"][rx][-1] - c["t_clock"][rx][0]))
    serial_bytes = int(sum(int(v.sum()) for v in serial.values()))
    missing = sum(s["missing"] for s in streams.values())
    repeats = sum(s["repeats"] for s in streams.values())
    health = {k: ev_kinds.count(k) for k in sorted(set(ev_kinds))}

    lag = json.loads(lag_path.read_text()) if lag_path.exists() else {}
    calls = [tuple(c) for c in json.loads(trace_path.read_text())] if trace_path.exists() else []
    steady_cpu = at_sigint.get("cpu", math.nan) - at_file.get("cpu", math.nan)
    steady_wall = at_sigint["t"] - at_file["t"]

    rows = [
        (
            "exit status",
            f"{rc} (state {state!r}), {done} postures recorded ({valid} valid, "
            f"{retried} retried), {len(progress)} progress lines",
        ),
        ("recorded span", f"{span:.1f} s of clock time in /raw/can"),
        (
            "CAN frames: simulator sent",
            f"{sent} ({sent / span:,.0f} frames/s)" if span else str(sent),
        ),
        (
            "CAN frames: rx rows recorded",
            f"{rx_rows} (sent - recorded = {sent - rx_rows}; see the note on the boundaries)",
        ),
        ("CAN frames: missing by SEQ", f"{missing} in {len(streams)} streams, {repeats} repeats"),
        ("servo commands: tx rows / received", f"{tx_rows} / {cmds}"),
        ("serial bytes: recorded / meter wrote", f"{serial_bytes} / {meter}"),
        (
            "largest receipt gap within a stream",
            max(
                ((f"{1e3 * s['max_dt']:.1f} ms ({name})") for name, s in streams.items()),
                key=lambda x: float(x.split()[0]),
                default="n/a",
            ),
        ),
        ("health and runtime events", str(health)),
    ]
    if lag.get("count"):
        rows += [
            (
                "loop lag (5 ms sleeper) p50 / p99 / max",
                f"{ms(lag['p50_s'])} / {ms(lag['p99_s'])} / {ms(lag['max_s'])} over "
                f"{lag['count']} wakes; {lag['late_count']} more than 1 ms late",
            ),
            (
                "  floor: idle loop, p50 / p99 / max",
                f"{ms(base['p50_s'])} / {ms(base['p99_s'])} / {ms(base['max_s'])} over "
                f"{base['count']} wakes; {base['late_count']} more than 1 ms late",
            ),
        ]
        per = lag.get("per_second", [])
        if len(per) > 2:
            n = sorted(k for _, k, _ in per[1:-1])  # whole seconds only
            rows.append(
                (
                    f"  wakes per second ({1 / lag['period_s']:.0f} with no lag)",
                    f"min {n[0]}, median {n[len(n) // 2]}, max {n[-1]}; "
                    f"{sum(k < 50 for k in n)} of {len(n)} seconds with fewer than 50 "
                    "(the loop congested: per-wake percentiles under-weight such seconds)",
                )
            )
        if len(per) > 10:
            steady = [m for s, _, m in per if 10 <= s < per[-1][0] - 2]
            if steady:
                rows.append(("  max lag from second 10 to 2 s before the end", ms(max(steady))))
    else:
        rows.append(("loop lag", f"no report ({lag_path.name} missing or empty)"))
    rows += [
        (
            "CPU share of daq run",
            f"{100 * steady_cpu / steady_wall:.0f} % of one CPU while "
            f"recording ({steady_cpu:.1f} s in {steady_wall:.1f} s); whole command "
            f"{child.cpu:.1f} s CPU in {child.wall:.1f} s wall "
            f"({100 * child.cpu / child.wall:.0f} %)",
        ),
    ]
    for which, label in (("main", "event loop thread"), ("other", "other threads (CAN readers)")):
        run = sched_sigint[which]["run"] - sched_file[which]["run"]
        wait = sched_sigint[which]["wait"] - sched_file[which]["wait"]
        rows.append(
            (
                f"  {label}",
                f"on a CPU {run:.1f} s ({100 * run / steady_wall:.0f} %), runnable but waiting "
                f"for a CPU {wait:.1f} s ({100 * wait / steady_wall:.0f} %) while recording",
            )
        )
    load = child.load_line().removeprefix("machine: ")
    how = (
        "python -m daq.cli run examples/campaign.toml --set rig=rig.toml"
        + (f" --set rig.backend={backend}" if backend != "sim" else "")
        + f" --no-identify, SIGINT {args.seconds:g} s after the run file appeared"
        + (" (30 s instead of 60 s to fit make bench in 10 minutes)" if args.seconds < 60 else "")
        + "; drivers, runtime and recorder"
        + (
            "; Recorder._flush, _Table.write, _Table._put and CampaignRuntime._drain_once timed in "
            "the child"
            if args.trace
            else ""
        )
    )
    figs.add(
        f"{flabel}: CAN frames lost (SEQ gaps in the run file)",
        missing,
        "frames",
        goal=("==", 0),
        how=how + f"; {rx_rows:,} rx rows of {len(streams)} streams over {span:.1f} s",
        load=load,
        note=f"{repeats} repeats; health events {health}",
    )
    if lag.get("count"):
        for q in ("p50", "p99", "max"):
            figs.add(
                f"{flabel}: event-loop lag, {q}",
                1e3 * lag[f"{q}_s"],
                "ms",
                goal=("<=", GOAL_LAG_P99_MS) if q == "p99" else None,
                baseline=1e3 * base[f"{q}_s"],
                baseline_name="idle loop of the benchmark (machine floor)",
                how=how + "; daq's own monitor HEXDAQ_LOOP_LAG (5 ms sleeper on daq run's loop)",
                load=load,
                note=f"{lag['late_count']} of {lag['count']} wakes more than 1 ms late",
            )
    else:
        figs.missing(f"{flabel}: event-loop lag, p99", "no lag report", "ms", goal=("<=", 1.0))
    figs.add(
        f"{flabel}: CPU share of daq run while recording",
        100 * steady_cpu / steady_wall,
        "% of one CPU",
        how=how + "; /proc/PID/stat of the daq run process (every thread), file to SIGINT",
        load=load,
    )
    print(f"-- figures, part 2 ({backend}, real time, 1 kHz boards, {args.seconds:g} s)")
    table(rows)
    if warnings:
        print(f"   daq run's stderr ({len(warnings)} lines besides progress), first lines:")
        for line in warnings[:8]:
            print("     ", line[:160])
    held = [c for c in calls if c[0].startswith("recorder") and c[1] < t_sigint]
    if held:
        longest = max(held, key=lambda c: c[2])
        figs.add(
            f"{flabel}: the recorder's longest hold of the loop while recording",
            1e3 * longest[2],
            "ms",
            how=how + "; Recorder._flush, _Table.write and _Table._put (a column) timed in the "
            "child (monotonic clock, on the loop), until SIGINT (the close after it not counted)",
            load=load,
            note=f"{longest[0]}; {len(held)} calls, {sum(c[2] for c in held):.2f} s in all",
        )
    if calls:
        report_calls(calls, lag)
    print(
        "   note: sim_counts 'start' is read just after the runtime adds its taps, 'end' after "
        "runtime.stop() removed them and awaited its tasks: frames the simulator sent in between "
        "(on real time, whole catch-up bursts) count in 'end' without a row; the sequence "
        "numbers tell losses inside the recorded span."
    )


def report_calls(calls: list[tuple[str, float, float, float]], lag: dict[str, Any]) -> None:
    """Durations of the traced calls (the loop is held for each: wall time, and the thread's CPU
    time within it), and what held the loop at the monitor's largest lags."""
    print("   the loop held by traced calls (each runs on the loop; wall time, CPU time):")
    by: dict[str, list[tuple[float, float]]] = {}
    for label, _, d, c in calls:
        by.setdefault(label, []).append((d, c))
    for label, dc in sorted(by.items()):
        a, c = np.array(dc).T
        print(
            f"     {label:<20} {len(a):>5} calls: wall p50 {ms(np.percentile(a, 50))}, "
            f"p99 {ms(np.percentile(a, 99))}, max {ms(a.max())}, total {a.sum():.2f} s; "
            f"CPU p50 {ms(np.percentile(c, 50))}, max {ms(c.max())}"
        )
    longest = max(calls, key=lambda c: c[2])
    print(
        f"     longest: {longest[0]} of {ms(longest[2])}, "
        f"{longest[1] - calls[0][1]:.1f} s after the first traced call"
    )
    worst = lag.get("worst", [])
    if not worst:
        return
    print(f"   the monitor's {len(worst)} largest lags and the traced calls that overlapped them:")
    t0 = lag.get("t0_loop") or 0.0
    for w in worst[:10]:
        wake, due = w["t_loop"], w["t_loop"] - w["lag_s"]
        held = [c for c in calls if c[1] < wake and c[1] + c[2] > due]
        what = ", ".join(f"{c[0]} {ms(c[2])} (CPU {ms(c[3])})" for c in held) or "no traced call"
        print(f"     {ms(w['lag_s'])} at {wake - t0:7.2f} s: {what}")
    matched = sum(
        any(c[1] < w["t_loop"] and c[1] + c[2] > w["t_loop"] - w["lag_s"] for c in calls)
        for w in worst
    )
    print(f"     {matched} of the {len(worst)} largest lags overlap a traced call")


def code_line() -> str:
    """Which code is measured: the git commit, and whether the working tree differs from it."""
    try:
        head = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.splitlines()
    except (OSError, subprocess.CalledProcessError):
        return "code: not a git checkout"
    return f"code: commit {head}" + (
        f", with uncommitted changes to {len(dirty)} tracked files" if dirty else ""
    )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--part", choices=("stepped", "realtime", "both"), default="both")
    ap.add_argument("--postures", type=int, default=1000, help="stepped part (default 1000)")
    ap.add_argument("--strategy", default="optimal", help="stepped part: postures.strategy")
    ap.add_argument(
        "--no-identify",
        dest="identify",
        action="store_false",
        help="stepped part: skip the identification at the end",
    )
    ap.add_argument("--seconds", type=float, default=60.0, help="realtime part (default 60)")
    ap.add_argument(
        "--baseline-seconds",
        type=float,
        default=10.0,
        help="realtime part: the idle-loop floor (default 10)",
    )
    ap.add_argument(
        "--no-trace",
        dest="trace",
        action="store_false",
        help="realtime part: the plain command, without timing the recorder",
    )
    ap.add_argument(
        "--backends", default="sim,sim-process", help="realtime part: rig.backend values"
    )
    ap.add_argument(
        "--stop-after",
        type=float,
        metavar="S",
        help="stepped part: SIGINT S seconds after the first posture (what fits), extrapolate",
    )
    add_json_argument(ap)
    ap.add_argument("--keep", metavar="DIR", help="keep the run files in DIR (default: removed)")
    args = ap.parse_args()
    if args.keep:
        work = Path(args.keep)
        work.mkdir(parents=True, exist_ok=True)
    else:
        work = Path(tempfile.mkdtemp(prefix="hexdaq-bench-"))
    print(code_line())
    figs = Figures("campaign")
    try:
        if args.part in ("stepped", "both"):
            stepped(args, work, figs)
        if args.part in ("realtime", "both"):
            for backend in [b for b in args.backends.split(",") if b]:
                realtime(args, work, figs, backend)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    finish(figs, args.json)


if __name__ == "__main__":
    main()
