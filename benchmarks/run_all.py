"""`make bench`: every benchmark, one after the other, and one table of every figure.

Each benchmark runs as its own process, `python benchmarks/NAME.py --json TMP ARGS` (the arguments
below, chosen so that the whole run fits in 10 minutes on a 2-core machine), with its output
shown as it comes. Their figures are gathered into `benchmarks/results.json` (through the
project's safe writer) with the machine's load at the start and end of the whole run, each
benchmark's wall time and exit status, and the commit measured; the table (figure, value, goal,
baseline, ratio, met) is printed at the end and written as Markdown to `benchmarks/TABLE.md`. A
benchmark that fails or overruns its time limit keeps its place: a figure that says so, met
false. Figures are never dropped for missing their goal.

Run: python benchmarks/run_all.py [--only NAME,...] [--out results.json] [--table TABLE.md]
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

from figures import (
    ROOT,
    Figure,
    Figures,
    load_text,
    markdown_table,
    print_table,
    read_figures,
    write_json,
)

HERE = Path(__file__).resolve().parent
GOAL_TOTAL_S = 600.0

# name, arguments, time limit (s)
BENCHMARKS: list[tuple[str, list[str], float]] = [
    ("identify", ["--repeat", "3"], 240),
    ("plan", [], 60),
    ("margins", [], 60),
    ("optimal_vs_random", ["--plans", "2", "--truths", "3"], 120),
    ("recorder", [], 60),
    ("transport", ["--seconds", "30"], 200),
    (
        "campaign",
        ["--part", "both", "--postures", "10000", "--strategy", "random", "--no-identify"]
        + ["--stop-after", "45", "--seconds", "30", "--baseline-seconds", "5"],
        300,
    ),
    ("replay", ["--repeat", "1"], 120),
    ("study", ["--campaigns", "24"], 120),
]


def commit() -> str:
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
        return "not a git checkout"
    return head + (f" with uncommitted changes to {len(dirty)} tracked files" if dirty else "")


def run_one(name: str, args: list[str], limit: float, out: Path) -> tuple[int | None, float]:
    """Run one benchmark, its output passed through; (exit status or None on timeout, wall s)."""
    cmd = [sys.executable, str(HERE / f"{name}.py"), "--json", str(out), *args]
    print(f"\n===== benchmarks/{name}.py {' '.join(args)}  ({load_text()})", flush=True)
    t0 = time.monotonic()
    p = subprocess.Popen(
        cmd, cwd=ROOT, env={**os.environ, "HEXDAQ_BENCH_DRIVER": "1"}, start_new_session=True
    )
    try:
        rc: int | None = p.wait(timeout=limit)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGINT)
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        rc = None
    return rc, time.monotonic() - t0


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--only", help="comma-separated benchmark names (default: all)")
    ap.add_argument("--out", type=Path, default=HERE / "results.json")
    ap.add_argument("--table", type=Path, default=HERE / "TABLE.md")
    args = ap.parse_args()
    chosen = BENCHMARKS
    if args.only:
        names = [n for n in args.only.split(",") if n]
        unknown = sorted(set(names) - {b[0] for b in BENCHMARKS})
        if unknown:
            raise SystemExit(f"run_all.py: unknown benchmark(s) {', '.join(unknown)}")
        chosen = [b for b in BENCHMARKS if b[0] in names]
    started = datetime.now(UTC)
    load_start, t0 = load_text(), time.monotonic()
    figures: list[Figure] = []
    runs = []
    driver = Figures("run_all")
    with tempfile.TemporaryDirectory(prefix="hexdaq-bench-") as tmp:
        for name, bargs, limit in chosen:
            out = Path(tmp) / f"{name}.json"
            load0 = load_text()
            rc, wall = run_one(name, bargs, limit, out)
            load1 = load_text()
            got = read_figures(out) if out.exists() else []
            figures += got
            runs.append(
                {
                    "benchmark": name,
                    "args": bargs,
                    "exit": rc,
                    "wall_s": wall,
                    "figures": len(got),
                    "load_start": load0,
                    "load_end": load1,
                }
            )
            if rc != 0 or not got:
                why = "timed out" if rc is None else f"exit status {rc}"
                driver.missing(
                    f"benchmarks/{name}.py ran to its end",
                    f"{why} after {wall:.0f} s (limit {limit:.0f} s); {len(got)} figures kept",
                    goal=("==", 1),
                )
            driver.add(
                f"benchmarks/{name}.py: wall time", wall, "s", how=f"arguments: {' '.join(bargs)}"
            )
    total = time.monotonic() - t0
    load_end = load_text()
    driver.add(
        "make bench: total wall time",
        total,
        "s",
        goal=("<=", GOAL_TOTAL_S) if not args.only else None,
        how=f"every benchmark in turn; {load_start} at the start, {load_end} at the end",
        load=f"{load_start} at the start, {load_end} at the end",
    )
    figures += driver.figures
    met = [f.met for f in figures if f.met is not None]
    header = (
        f"commit {commit()}; {started:%Y-%m-%d %H:%M} UTC; {total:.0f} s in all; "
        f"{load_start} at the start, {load_end} at the end; "
        f"{sum(met)} of {len(met)} goals met"
    )
    doc = {
        "kind": "hexdaq-bench-results",
        "started_utc": started.isoformat(timespec="seconds"),
        "duration_s": total,
        "load_start": load_start,
        "load_end": load_end,
        "commit": commit(),
        "python": sys.version.split()[0],
        "cpus": os.cpu_count(),
        "runs": runs,
        "figures": [f.as_dict() for f in figures],
    }
    write_json(args.out, doc, option="results.json")
    print()
    print_table(figures, title=f"make bench: {header}")
    md = (
        "# `make bench`\n\n"
        f"{header}. Every figure with how it was measured and the load during it: "
        "`benchmarks/results.json`; how each benchmark measures: `benchmarks/README.md`. Ratio: "
        "above 1 where the project does better than the baseline (baseline / value for times, "
        "latencies, lags, CPU and sizes; value / baseline for rates: `ratio_means` in "
        "results.json).\n\n"
        + markdown_table(figures)
        + "\nThe machine's load (1, 5, 15 min averages) while each benchmark ran:\n\n"
        + "| benchmark | arguments | wall s | exit | load at its start | load at its end |\n"
        + "|---|---|---|---|---|---|\n"
        + "".join(
            f"| {r['benchmark']} | {' '.join(r['args'])} | {r['wall_s']:.0f} | "
            f"{'timed out' if r['exit'] is None else r['exit']} | "
            f"{r['load_start']} | {r['load_end']} |\n"
            for r in runs
        )
    )
    for r in runs:
        print(
            f"{r['benchmark']:<18} {r['wall_s']:>5.0f} s  exit {r['exit']}  "
            f"{r['load_start']} -> {r['load_end']}"
        )
    write_table(args.table, md)
    print(f"\nfigures written to {args.out.name} and {args.table.name} ({total:.0f} s)")


def write_table(path: Path, text: str) -> None:
    """The Markdown table through the safe writer (a new file, or the previous table)."""
    from daq.safe_write import Output, check_outputs, write_text

    def previous_table(p: Path) -> bool:
        try:
            return p.read_text(encoding="utf-8").startswith("# `make bench`")
        except (OSError, UnicodeDecodeError):
            return False

    check_outputs([Output(path, "--table", replaces=previous_table)])
    write_text(path, text)


if __name__ == "__main__":
    main()
