"""Benchmark of the recorder (daq/recorder.py) against plain h5py appends of the same data.

The data: `--postures` (50) postures, each with `--frames` (10,000) raw CAN frames, 50 serial
chunks, 2 events and its posture row, about what the 1 kHz rig gives in the 1.2 s of a posture
(8,600 frames/s). Every row is built before the clock starts, in the form each writer takes: the
recorder's rows (dicts, as the runtime hands them over), numpy arrays of the posture's rows for
plain h5py; building them is timed for neither.

- ours: `Recorder.create` (SWMR, Fletcher-32 on every chunk, chunks of 1,024 rows), the rows of a
  posture by `Recorder.add`, then `Recorder.add_posture` (write, flush, fsync), then `close`;
  `flush_interval_s` is set beyond the run, so that the only flushes are those at the posture
  boundaries, as in the baseline;
- baseline: `h5py.File(path, "w", libver=("v110", "v114"), rdcc_nbytes=...)` (the recorder's
  chunk cache), the same datasets with the same chunk shape (1,024 rows) and no checksum, no
  SWMR; at each posture boundary every dataset resized once and written from the arrays,
  `flush()` and `os.fsync` of the file, as the recorder does.

Both timed the same way: --repeat (3) runs each, in turns, best wall time (perf_counter) and best
CPU time (process_time), each into a new file in the same directory. Figures: rows and raw frames
per second, and the file's bytes per raw frame.

Run: python benchmarks/recorder.py [--postures 50] [--frames 10000] [--repeat 3] [--json OUT]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from figures import Figures, add_json_argument, finish

from daq.recorder import (
    CHUNK_CACHE_BYTES,
    CHUNK_ROWS,
    Layout,
    Recorder,
    can_columns,
    event_columns,
    required_posture_columns,
    serial_columns,
)
from daq.runfile import LIBVER

SERIAL_PER_POSTURE = 50
EVENTS_PER_POSTURE = 2
TABLES = {
    "raw/can/can": can_columns(),
    "raw/serial/lvdt": serial_columns(),
    "events": event_columns(),
}


def fill(columns: list[Any], n: int, known: dict[str, np.ndarray], rng: Any) -> dict:
    """Arrays for every column (whatever the recorder's layout is now): the known ones given,
    the others random bytes of the column's dtype and shape."""
    out = {}
    for c in columns:
        if c.name in known:
            out[c.name] = np.asarray(known[c.name], dtype=c.h5dtype())
        elif c.h5dtype().kind == "S":
            out[c.name] = np.array([b"benchmark"] * n, dtype=c.h5dtype())
        else:
            raw = rng.integers(0, 256, (n, *c.shape, c.h5dtype().itemsize), dtype=np.uint8)
            out[c.name] = raw.view(c.h5dtype()).reshape(n, *c.shape)
            if c.h5dtype().kind == "f":
                out[c.name] = np.nan_to_num(out[c.name])
    return out


def make_data(postures: int, frames: int, seed: int = 1) -> list[dict[str, dict[str, np.ndarray]]]:
    """Per posture, per table (and "postures"), the column arrays."""
    rng = np.random.default_rng(seed)
    out = []
    t = 0.0
    for k in range(postures):
        ts = t + np.arange(frames) / 8600.0
        t = float(ts[-1]) + 1e-3
        can = fill(
            TABLES["raw/can/can"],
            frames,
            {
                "t_clock": ts,
                "t_host": ts + 1.7e9,
                "stamp": ts + 1.7e9,
                "id": rng.integers(0x100, 0x120, frames),
                "flags": np.zeros(frames),
                "dlc": np.full(frames, 8),
                "data": rng.integers(0, 256, (frames, 8)),
            },
            rng,
        )
        m, e = SERIAL_PER_POSTURE, EVENTS_PER_POSTURE
        ts_m = ts[:: max(frames // m, 1)][:m]
        serial = fill(
            TABLES["raw/serial/lvdt"],
            m,
            {
                "t_clock": ts_m,
                "t_host": ts_m + 1.7e9,
                "flags": np.zeros(m),
                "length": np.full(m, 11),
            },
            rng,
        )
        events = fill(
            TABLES["events"],
            e,
            {"t_clock": ts[:e], "t_host": ts[:e] + 1.7e9, "posture": np.full(e, k)},
            rng,
        )
        posture = fill(required_posture_columns(), 1, {"valid": np.ones(1, bool)}, rng)
        for c in required_posture_columns():
            if c.h5dtype().kind == "f":
                posture[c.name] = rng.normal(size=(1, *c.shape))
        out.append(
            {"raw/can/can": can, "raw/serial/lvdt": serial, "events": events, "postures": posture}
        )
    return out


def as_rows(cols: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    n = len(next(iter(cols.values())))
    return [{k: v[i] for k, v in cols.items()} for i in range(n)]


def ours(path: Path, rows: list[dict[str, list[dict[str, Any]]]]) -> None:
    layout = Layout(strings={"model/nominal": "benchmark"}, tables=TABLES)
    rec = Recorder.create(path, layout, flush_interval_s=1e9)
    with rec:
        for posture in rows:
            for table in TABLES:
                for r in posture[table]:
                    rec.add(table, r)
            rec.add_posture(posture["postures"][0])


def plain(path: Path, data: list[dict[str, dict[str, np.ndarray]]]) -> None:
    cols = {"postures": required_posture_columns(), **TABLES}
    with h5py.File(path, "w", libver=LIBVER, rdcc_nbytes=CHUNK_CACHE_BYTES) as f:
        f.create_dataset("model/nominal", data="benchmark", dtype=h5py.string_dtype())
        ds = {}
        for table, columns in cols.items():
            g = f.require_group(table)
            for c in columns:
                ds[table, c.name] = g.create_dataset(
                    c.name,
                    shape=(0, *c.shape),
                    maxshape=(None, *c.shape),
                    dtype=c.h5dtype(),
                    chunks=(CHUNK_ROWS, *c.shape),
                )
        n = dict.fromkeys(cols, 0)
        for posture in data:
            for table, columns in cols.items():
                arrays = posture[table]
                m = len(next(iter(arrays.values())))
                for c in columns:
                    d = ds[table, c.name]
                    d.resize((n[table] + m, *c.shape))
                    d[n[table] : n[table] + m] = arrays[c.name]
                n[table] += m
            f.flush()
            os.fsync(f.id.get_vfd_handle())


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--postures", type=int, default=50)
    ap.add_argument("--frames", type=int, default=10_000, help="raw CAN frames per posture")
    ap.add_argument("--repeat", type=int, default=3)
    add_json_argument(ap)
    args = ap.parse_args()
    data = make_data(args.postures, args.frames)
    rows = [{t: as_rows(cols) for t, cols in p.items()} for p in data]
    n_rows = sum(len(next(iter(c.values()))) for p in data for c in p.values())
    n_frames = args.postures * args.frames
    work = Path(tempfile.mkdtemp(prefix="hexdaq-bench-"))
    fns = {"ours": lambda p: ours(p, rows), "plain": lambda p: plain(p, data)}
    walls: dict[str, list[float]] = {k: [] for k in fns}
    cpus: dict[str, list[float]] = {k: [] for k in fns}
    size: dict[str, int] = {}
    try:
        for i in range(args.repeat):
            for k, fn in fns.items():
                path = work / f"{k}-{i}.h5"
                c0, t0 = time.process_time(), time.perf_counter()
                fn(path)
                walls[k].append(time.perf_counter() - t0)
                cpus[k].append(time.process_time() - c0)
                size[k] = path.stat().st_size
                path.unlink()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    figs = Figures("recorder")
    how = (
        f"{args.postures} postures x {args.frames:,} CAN frames (+{SERIAL_PER_POSTURE} serial "
        f"chunks, {EVENTS_PER_POSTURE} events, 1 posture row each: {n_rows:,} rows); fsync at "
        f"every posture boundary in both; chunks of {CHUNK_ROWS} rows in both; best of "
        f"{args.repeat} runs each, in turns; baseline: plain h5py appends of the same arrays, "
        "one resize and write per dataset per posture, no SWMR, no checksum"
    )
    for kind, vals in (("wall", walls), ("CPU", cpus)):
        o, b = min(vals["ours"]), min(vals["plain"])
        figs.add(
            f"recorder: rows per second ({kind})",
            n_rows / o,
            "rows/s",
            baseline=n_rows / b,
            baseline_name="plain h5py",
            ratio=(n_rows / o) / (n_rows / b),
            ratio_means="ours / baseline",
            how=how,
        )
        figs.add(
            f"recorder: raw CAN frames per second ({kind})",
            n_frames / o,
            "frames/s",
            baseline=n_frames / b,
            baseline_name="plain h5py",
            ratio=(n_frames / o) / (n_frames / b),
            ratio_means="ours / baseline",
            how=how,
            note="the 1 kHz rig sends about 8,600 frames/s",
        )
    figs.add(
        "recorder: file bytes per raw CAN frame",
        size["ours"] / n_frames,
        "B",
        baseline=size["plain"] / n_frames,
        baseline_name="plain h5py",
        how=how,
    )
    for k in fns:
        print(
            f"{k:<6} wall {min(walls[k]):.3f} s (runs {', '.join(f'{w:.3f}' for w in walls[k])}), "
            f"CPU {min(cpus[k]):.3f} s, {size[k]:,} bytes"
        )
    finish(figs, args.json)


if __name__ == "__main__":
    main()
