"""Benchmark of `daq study`: synthetic campaigns and their identifications per second on Dask's
local cluster with 1 and with 2 worker processes.

The study: the default rig (examples/hexaslide.toml), Table-I-like errors, `--postures` (50)
random postures a campaign, `--campaigns` (20) seeds, written to a temporary directory. Each
worker count runs the real command, `python -m daq.cli study STUDY.toml --workers N --out DIR`,
as a child process, once, in turns. Two figures per count: campaigns per wall second of the whole
command (imports, the cluster's start and stop included), and the command's own figure (its
last line: "N campaigns ... in S s", the cells alone). The ratio of 2 workers over 1 is the
scaling on this 2-core machine (which other processes share: see the load). When the command is
not there (`daq study --help` fails), every figure says so, with no number.

Run: python benchmarks/study.py [--postures 50] [--campaigns 20] [--json OUT]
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

from figures import Figures, add_json_argument, finish, load_text

ROOT = Path(__file__).resolve().parent.parent
OWN = re.compile(r"(\d+) campaigns .* in ([\d.]+) s \(([\d.]+) campaigns/s\)")


def available(command: str) -> bool:
    r = subprocess.run(
        [sys.executable, "-m", "daq.cli", command, "--help"], capture_output=True, text=True
    )
    return r.returncode == 0


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--postures", type=int, default=50)
    ap.add_argument("--campaigns", type=int, default=20)
    ap.add_argument("--workers", default="1,2")
    add_json_argument(ap)
    args = ap.parse_args()
    figs = Figures("study")
    counts = [int(w) for w in args.workers.split(",") if w]
    if not available("study"):
        for w in counts:
            figs.missing(f"daq study, {w} worker(s): campaigns per second", "command missing")
        finish(figs, args.json)
        return
    work = Path(tempfile.mkdtemp(prefix="hexdaq-bench-"))
    try:
        shutil.copy(ROOT / "examples" / "hexaslide.toml", work / "hexaslide.toml")
        (work / "study.toml").write_text(
            '[study]\nname = "bench"\nseed = 1\noutput = "out"\n[grid]\n'
            'rigs = ["hexaslide.toml"]\nerrors = ["table1"]\nstrategies = ["random"]\n'
            f"postures = [{args.postures}]\nseeds = {args.campaigns}\n"
        )
        results = {}
        for w in counts:
            load0 = load_text()
            t0 = time.perf_counter()
            r = subprocess.run(
                [sys.executable, "-m", "daq.cli", "study", "study.toml", "--workers", str(w)]
                + ["--out", f"out-{w}"],
                cwd=work,
                capture_output=True,
                text=True,
            )
            wall = time.perf_counter() - t0
            own = OWN.search(r.stdout + r.stderr)
            results[w] = (
                r.returncode,
                wall,
                own,
                f"{load0} at the start, {load_text()} at the end",
            )
            print(
                f"{w} worker(s): exit {r.returncode}, {wall:.1f} s; {own.group(0) if own else ''}"
            )
            if r.returncode:
                print((r.stdout + r.stderr)[-2000:])
    finally:
        shutil.rmtree(work, ignore_errors=True)
    how = (
        f"python -m daq.cli study (a {args.campaigns}-campaign grid: default rig, table1 errors, "
        f"{args.postures} random postures each) --workers N on a new local Dask cluster, a "
        "child process, one run per worker count"
    )
    one = results.get(1)
    for w, (rc, wall, own, load) in results.items():
        if rc:
            figs.missing(f"daq study, {w} worker(s): campaigns per second", f"exit {rc}")
            continue
        base = None if one is None or w == 1 or one[0] else args.campaigns / one[1]
        figs.add(
            f"daq study, {w} worker(s): campaigns per second (whole command)",
            args.campaigns / wall,
            "campaigns/s",
            baseline=base,
            baseline_name="1 worker" if base else "",
            ratio=None if base is None else (args.campaigns / wall) / base,
            ratio_means="this / 1 worker" if base else "",
            how=how + f"; {wall:.1f} s wall, the cluster's start and stop included",
            load=load,
        )
        if own:
            ob = None
            if w != 1 and one is not None and one[2] is not None:
                ob = float(one[2].group(3))
            figs.add(
                f"daq study, {w} worker(s): campaigns per second (the command's own figure)",
                float(own.group(3)),
                "campaigns/s",
                baseline=ob,
                baseline_name="1 worker" if ob else "",
                ratio=None if ob is None else float(own.group(3)) / ob,
                ratio_means="this / 1 worker" if ob else "",
                how=how + f"; its last line: {own.group(0)}",
                load=load,
            )
    finish(figs, args.json)


if __name__ == "__main__":
    main()
