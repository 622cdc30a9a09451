"""Benchmark of `daq replay --speed max`: how many times faster than the original run it replays.

The original: a run of the 1 kHz rig in real time (`daq run examples/campaign.toml --set
rig=rig.toml --set postures.count=N --no-identify`, N = `--postures`, 2), recorded by the real
command into a temporary directory. Its run time is the span of clock time its raw CAN frames
cover (at speed 1 the clock is real time). Then the real command `python -m daq.cli replay
ORIG.h5 --out REPLAY.h5 --speed max --no-identify`, a child process, `--repeat` (2) times, best
wall time of the whole command (imports and opening the file included), and the command's own
figure (its last line: "W s of wall time for C s of recorded clock time", the replay proper).
Figure: original run time over replay wall time, the goal (>= 50) on the replay proper (like for
like: the original's run time is its clock span, without its start-up either). When the
command is not there (`daq replay --help` fails) the figure says so, with no number.

Run: python benchmarks/replay.py [--postures 2] [--repeat 2] [--json OUT]
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
from figures import Figures, add_json_argument, finish, load_text

ROOT = Path(__file__).resolve().parent.parent
GOAL_MULTIPLE = 50.0
NAME = "daq replay --speed max: original run time / replay wall time"
OWN = re.compile(r"([\d.]+) s of wall time for ([\d.]+) s of recorded clock time")


def available(command: str) -> bool:
    r = subprocess.run(
        [sys.executable, "-m", "daq.cli", command, "--help"], capture_output=True, text=True
    )
    return r.returncode == 0


def clock_span(path: Path) -> tuple[float, int]:
    """Clock seconds the raw CAN frames of a run file cover, and how many frames there are."""
    lo, hi, n = np.inf, -np.inf, 0
    with h5py.File(path, "r") as f:
        for g in f["raw/can"].values():
            t = g["t_clock"][()]
            if t.size:
                lo, hi, n = min(lo, float(t.min())), max(hi, float(t.max())), n + t.size
    return hi - lo, n


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--postures", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=2)
    add_json_argument(ap)
    args = ap.parse_args()
    figs = Figures("replay")
    goal = (">=", GOAL_MULTIPLE)
    if not available("replay"):
        figs.missing(NAME, "command missing", "x", goal=goal)
        finish(figs, args.json)
        return
    work = Path(tempfile.mkdtemp(prefix="hexdaq-bench-"))
    try:
        orig = work / "orig.h5"
        t0 = time.perf_counter()
        r = subprocess.run(
            [sys.executable, "-m", "daq.cli", "run", str(ROOT / "examples" / "campaign.toml")]
            + ["--set", "rig=rig.toml", "--set", f"postures.count={args.postures}"]
            + ["--set", "postures.strategy=random", "--set", "identify.enabled=false"]
            + ["--no-identify", "--out", orig.name],
            cwd=work,
            capture_output=True,
            text=True,
        )
        orig_wall = time.perf_counter() - t0
        if r.returncode or not orig.exists():
            figs.missing(NAME, f"the original run failed (exit {r.returncode})", "x", goal=goal)
            print(r.stderr[-2000:])
            finish(figs, args.json)
            return
        span, frames = clock_span(orig)
        walls, own, load0, rc, err = [], [], load_text(), 0, ""
        for i in range(args.repeat):
            t0 = time.perf_counter()
            p = subprocess.run(
                [sys.executable, "-m", "daq.cli", "replay", orig.name, "--out"]
                + [f"replay-{i}.h5", "--speed", "max", "--no-identify"],
                cwd=work,
                capture_output=True,
                text=True,
            )
            walls.append(time.perf_counter() - t0)
            m = OWN.search(p.stdout)
            if m:
                own.append((float(m.group(1)), float(m.group(2))))
            rc, err = rc or p.returncode, err or p.stderr[-1500:]
        load = f"{load0} at the start, {load_text()} at the end"
        print(
            f"original: {span:.1f} s of clock time, {frames:,} CAN frames ({orig_wall:.1f} s for "
            f"the whole daq run); replays: {', '.join(f'{w:.2f}' for w in walls)} s, exit {rc}"
        )
        how = (
            f"original: daq run of {args.postures} postures on examples/rig.toml (1 kHz boards, "
            f"real time), {span:.1f} s of clock time, {frames:,} CAN frames; replay: python -m "
            f"daq.cli replay ORIG --out OUT --speed max --no-identify, best wall of {args.repeat} "
            "(whole command)"
        )
        if rc:
            print(err)
            last = err.strip().splitlines()[-1] if err.strip() else ""
            figs.missing(
                NAME, f"daq replay exited {rc}", "x", goal=goal, how=how, load=load, note=last
            )
        else:
            best = min(walls)
            if own:
                w_own, c_own = min(own)
                figs.add(
                    NAME + " (the replay proper)",
                    c_own / w_own,
                    "x",
                    goal=goal,
                    how=how + f"; the command's own line: {w_own:.2f} s of wall time for "
                    f"{c_own:.1f} s of recorded clock time (best of {len(own)})",
                    load=load,
                )
            else:
                figs.missing(NAME + " (the replay proper)", "no summary line", "x", goal=goal)
            figs.add(NAME + " (whole command)", span / best, "x", how=how, load=load)
            figs.add(
                "daq replay --speed max: wall time",
                best,
                "s",
                baseline=span,
                baseline_name="original run time",
                how=how,
                load=load,
            )
            figs.add(
                "daq replay --speed max: CAN frames per second",
                frames / best,
                "frames/s",
                how=how,
                load=load,
            )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    finish(figs, args.json)


if __name__ == "__main__":
    main()
