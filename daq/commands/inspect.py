"""`daq inspect RUN.h5`: what a run file holds, and for a file of `daq run` how its run went.

Works on a file that `daq run` is writing (read as a SWMR reader) and on one whose writer was
killed; see `daq.run_summary` for where each figure comes from.
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from daq.commands import args as types

T = TypeVar("T")
# a file being written can be caught between two columns of a growing table: read again
READ_ATTEMPTS = 3
READ_PAUSE_S = 0.2


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("inspect", parents=[common], help="summarise a run file")
    s.add_argument("run", type=types.path, metavar="RUN.h5")
    s.set_defaults(func=run)


def _being_written(path: Path) -> bool:
    from daq.hdf5_guard import call_with_deadline
    from daq.runfile import open_run_file

    def flags(p: Path) -> bool:
        with open_run_file(p) as f:
            return bool(f.swmr_mode)

    try:
        return call_with_deadline(flags, path)
    except Exception:
        return False


def _read(path: Path, read: Callable[[Path], T]) -> T:
    """`read(path)`; a file that a writer has open is read again after a pause when it fails."""
    from calib import InputError

    for attempt in range(READ_ATTEMPTS):
        try:
            return read(path)
        except InputError:
            if attempt == READ_ATTEMPTS - 1 or not _being_written(path):
                raise
            time.sleep(READ_PAUSE_S)
    raise AssertionError("unreachable")


def _counts(counts: dict[str, int]) -> str:
    return ", ".join(f"{k} {n}" for k, n in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))


def _seconds(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    if s < 120:
        return f"{s:.1f} s"
    return f"{int(s // 60)} min {s % 60:04.1f} s"


def _utc(t: float) -> str:
    return dt.datetime.fromtimestamp(t, dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _rms(r: dict[str, float | None]) -> str:
    def f(v: float | None, scale: float) -> str:
        return "?" if v is None else f"{v * scale:.4g}"

    xyz = " ".join(f(r[c], 1e3) for c in ("x", "y", "z"))
    return f"{xyz} mm, {f(r['phi'], 180.0 / math.pi)} deg"


def _print_run(s: Any, path: Path) -> None:
    from daq.console import shown
    from daq.runfile import torn_text

    planned = "?" if s.planned is None else str(s.planned)
    skipped = sum(s.skipped.values()) if s.skipped else 0
    line = f"  run: {s.completed} of {planned} planned postures completed, {s.valid} valid"
    line += f", {s.completed - s.valid} not valid"
    if skipped:
        line += f" (skipped: {_counts(s.skipped)})"
    retries = f"{s.retries} retr" + ("y" if s.retries == 1 else "ies")
    print(f"{line}, {s.retried} retried ({retries} in all)")
    if s.windows:
        windows = f"{s.windows} faulty window" + ("s" if s.windows != 1 else "")
        print(f"  faults: {windows} ({_counts(s.actions)}); by kind: {_counts(s.faults)}")
    else:
        print("  faults: none")
    if s.health:
        print(f"  health events of the drivers: {_counts(s.health)}")
    sessions = f"{s.sessions} session" + ("s: resumed" if s.sessions > 1 else "")
    clock, wall = _seconds(s.clock_s), _seconds(s.wall_s)
    if not s.stepped:
        print(f"  duration: {clock} on the clock, {wall} of wall time ({sessions})")
    elif s.sessions == 1 and s.clock_ratio > 0:  # the host times are those of a real-time run
        wall = _seconds(s.clock_s / s.clock_ratio)
        print(f"  duration: {clock} on the stepped clock, {wall} of wall time ({sessions})")
    else:
        print(f"  duration: {clock} on the stepped clock ({sessions})")
    state = shown(s.state) if s.state is not None else "? (no state attribute)"
    if s.open_for_writing:
        state += " (open for writing: being written, or its writer was killed)"
    elif s.state == "stopped":
        state += f" (continue with: daq run --resume {shown(path)})"
    # when the last row was written: its host time, or on the stepped clock (whose host times
    # are those of a real-time run) the file's modification time
    last = path.stat().st_mtime if s.stepped else s.last_row_t_host
    if last is not None and s.state != "complete":
        ago = time.time() - last
        state += f"; last row written {_utc(last)} ({_seconds(max(ago, 0.0))} ago)"
    print(f"  state: {state}")
    for table, rows in s.torn.items():
        print(f"  torn: {torn_text(table, rows)}: left out of the counts above")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from daq.console import shown
    from daq.run_summary import summarise
    from daq.runfile import list_datasets, read_run

    path = Path(args.run)
    data = _read(path, read_run)
    datasets = _read(path, list_datasets)  # every read before any line is printed
    summary = _read(path, summarise)
    attrs = data.attrs
    print(
        f"{shown(data.path)}: {shown(attrs.get('format'))} v{shown(attrs.get('format_version'))}, "
        f"created {shown(attrs.get('created', '?'))}"
    )
    for k, v in sorted(attrs.items()):
        if k not in ("format", "format_version", "created"):
            print(f"  {shown(k)} = {shown(v)}")
    n = len(data.measurements)
    print(
        f"  postures: {n}, valid {int(np.sum(data.valid))}, "
        f"finite {int(np.sum(data.measurements.finite()))}"
    )
    print(
        f"  nominal: {shown(data.nominal.name)}, L0 = {data.nominal.L0:.4f} m; "
        f"truth stored: {data.truth is not None}"
    )
    if data.open_for_writing:
        print("  open for writing (or its writer stopped without closing it)")
    if summary.daq_run:
        _print_run(summary, path)
    for ds in datasets:
        units = f"  [{shown(ds.units)}]" if ds.units else ""
        print(f"  /{shown(ds.name)}  {ds.shape} {ds.dtype}{units}")
    for c in summary.calibrations:
        if c.unreadable:
            print(f"  calibration {shown(c.name)}: {shown(c.unreadable)}")
            continue
        held = f", hold-out RMS after {_rms(c.holdout_rms_after)}" if c.holdout_rms_after else ""
        print(
            f"  calibration {shown(c.name)}: {shown(c.method)} from {c.n_postures} postures "
            f"({c.n_holdout} held out); RMS x y z, phi before {_rms(c.rms_before)}, "
            f"after {_rms(c.rms_after)}{held}"
        )
    return 0
