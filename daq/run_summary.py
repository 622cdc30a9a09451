"""What a run file says about its run, for `daq inspect`: for a file of `daq run`, postures
completed of planned, valid, skipped and retried, faults by kind, how long the run took on the
clock and on the wall, its state; for any run file, the calibrations saved in it.

Files are opened as `daq.runfile` opens them (only a regular HDF5 file; as a SWMR reader when a
writer has it open, or left it open when it was killed) and read with the deadline of
`daq.hdf5_guard`. A file that `daq run` is writing is summarised as far as it goes: a reader can
see one column of a growing table a row ahead of another, so each table is cut to the rows all
its columns have. Every dataset is checked for its type and shape before it is read; a damaged
one is an InputError naming it.

Where the figures come from:

- postures: `/postures/valid`, `retries` (per row, the attempts before the one recorded),
  `quality` (`ok`, or `skip:` and the kinds that made the window faulty);
- faults: the runtime's `fault` events in `/events`, one per faulty attempt, whose detail is
  `KINDS: ACTION`; a kind counts once per attempt that saw it, as the runtime names it (a
  driver's health event such as `SequenceGap`, or the runtime's own: `Invalid:CHANNEL` for an
  invalid reading, `Frozen:CHANNEL` for a flat inclinometer window, `InPositionTimeout`, ...);
  the drivers' health events in `/events` are counted by kind as well;
- sessions: the first run and every resume each begin with a `start` event and a clock from 0;
  a session lasts from its `start` to its last event, posture row or setpoint sent, on the
  clock (`t_clock`) and on the host's wall clock (`t_host`); rows are given to sessions by their
  host time. Not counted: the time a run spends connecting before its `start`, and after its
  last row (the move home is counted by its setpoints, not by its arrival).
"""

from __future__ import annotations

import collections
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from calib import InputError
from daq.hdf5_guard import call_with_deadline
from daq.runfile import H5_ERRORS, damaged, group_extent, h5_reason, open_run_file, posture_count

RUNTIME = "runtime"  # the source of the runtime's own events


@dataclasses.dataclass(frozen=True)
class Calibration:
    """One `/calibration/NNN` group: how it was identified and Table I's RMS (m, rad)."""

    name: str
    method: str
    n_postures: int
    n_holdout: int
    rms_before: dict[str, float | None]
    rms_after: dict[str, float | None]
    holdout_rms_after: dict[str, float | None] | None
    unreadable: str = ""  # why its summary could not be read (then the figures are empty)


@dataclasses.dataclass(frozen=True)
class RunSummary:
    """What `daq inspect` tells about a run file beyond its datasets."""

    daq_run: bool  # a file of `daq run` (the fields below up to `calibrations` are its)
    planned: int | None
    completed: int
    valid: int
    skipped: dict[str, int]  # recorded as not valid, by the kinds in their quality flag
    retried: int  # postures recorded after at least one faulty attempt
    retries: int  # faulty attempts that were tried again (the runtime's retry events)
    windows: int  # faulty attempts (the runtime's fault events)
    faults: dict[str, int]  # faulty attempts by kind
    actions: dict[str, int]  # what the fault policy did with them
    health: dict[str, int]  # the drivers' health events by kind (without Recovered)
    sessions: int
    clock_s: float
    wall_s: float  # from the rows' host times (on the stepped clock: those of a real-time run)
    stepped: bool  # run on the stepped clock (its host times are not when rows were written)
    clock_ratio: float  # clock seconds per wall second the last session achieved (nan: unknown)
    state: str | None
    open_for_writing: bool
    last_row_t_host: float | None  # host time of the last posture, runtime event or setpoint
    calibrations: tuple[Calibration, ...]
    # rows left out at the end of a growing table (`/events`, `/trajectory`) because a chunk
    # fails its checksum (torn when its writer was killed): table -> rows
    torn: dict[str, int] = dataclasses.field(default_factory=dict)


def _dataset(f: h5py.File, key: str, path: Path, kind: str, ndim: int) -> h5py.Dataset:
    try:
        ds = f.get(key)
    except H5_ERRORS as exc:
        raise InputError(str(path), "/" + key, f"cannot be opened ({h5_reason(exc)})") from None
    if not isinstance(ds, h5py.Dataset):
        raise InputError(str(path), "/" + key, "missing: not a run file of daq run")
    if ds.ndim != ndim or ds.dtype.kind not in kind:
        raise InputError(str(path), "/" + key, f"has type {ds.dtype} and shape {ds.shape}")
    return ds


def _columns(
    f: h5py.File, group: str, columns: dict[str, tuple[str, int]], path: Path
) -> tuple[dict[str, h5py.Dataset], int]:
    """The datasets of a growing table (`name: (dtype kinds, ndim)`) and the rows they all have."""
    ds = {name: _dataset(f, f"{group}/{name}", path, k, nd) for name, (k, nd) in columns.items()}
    return ds, min(d.shape[0] for d in ds.values())


def _rows(d: h5py.Dataset, a: int, b: int, path: Path) -> np.ndarray:
    try:
        return d[a:b]
    except H5_ERRORS as exc:
        raise InputError(str(path), d.name, damaged(d, exc) or h5_reason(exc)) from None


def _texts(a: np.ndarray) -> list[str]:
    return [bytes(x).decode("utf-8", "replace") for x in a]


ACTIONS = ("retry", "skip", "pause", "abort")


def _kinds(detail: str) -> tuple[list[str], str]:
    """A fault event's detail `KINDS: ACTION` as its kinds and its action; a fault event of
    another form (`adapt: why`) is its first word's kind, action "other"."""
    kinds, _, action = detail.rpartition(": ")
    if action not in ACTIONS:
        return [detail.partition(":")[0]], "other"
    return [k for k in kinds.split(",") if k], action


EVENT_CHUNK = 65536  # rows of /events read at a time (a flaky device can leave millions)


@dataclasses.dataclass
class _Events:
    faults: collections.Counter[str] = dataclasses.field(default_factory=collections.Counter)
    actions: collections.Counter[str] = dataclasses.field(default_factory=collections.Counter)
    health: collections.Counter[str] = dataclasses.field(default_factory=collections.Counter)
    retries: int = 0
    starts: list[tuple[float, float]] = dataclasses.field(default_factory=list)  # clock, host
    runtime: list[tuple[float, float]] = dataclasses.field(default_factory=list)
    torn: int = 0  # rows left out at the end: from the first chunk failing its checksum


def _events(f: h5py.File, path: Path) -> _Events:
    cols = {"t_clock": ("f", 1), "t_host": ("f", 1), "kind": ("S", 1), "source": ("S", 1)}
    ds, _ = _columns(f, "events", {**cols, "detail": ("S", 1)}, path)
    out = _Events()
    # the rows before a torn tail (the chunk a killed writer was writing) of any column
    n, out.torn = group_extent(f["events"], path)
    for a in range(0, n, EVENT_CHUNK):
        b = min(a + EVENT_CHUNK, n)
        kinds, sources = (
            _texts(_rows(ds["kind"], a, b, path)),
            _texts(_rows(ds["source"], a, b, path)),
        )
        mine = [i for i, s in enumerate(sources) if s == RUNTIME]
        if not mine:
            out.health.update(k for k in kinds if k != "Recovered")
            continue
        t_clock, t_host = _rows(ds["t_clock"], a, b, path), _rows(ds["t_host"], a, b, path)
        details = _rows(ds["detail"], a, b, path)
        for i, (kind, source) in enumerate(zip(kinds, sources, strict=True)):
            if source != RUNTIME:
                if kind != "Recovered":
                    out.health[kind] += 1
                continue
            out.runtime.append((float(t_clock[i]), float(t_host[i])))
            if kind == "start":
                out.starts.append((float(t_clock[i]), float(t_host[i])))
            elif kind == "retry":
                out.retries += 1
            elif kind == "fault":
                found, action = _kinds(bytes(details[i]).decode("utf-8", "replace"))
                out.faults.update(set(found))
                out.actions[action] += 1
    return out


def _last_of_sessions(
    f: h5py.File, group: str, bounds: list[float], path: Path
) -> tuple[list[tuple[float, float] | None], int]:
    """(t_clock, t_host) of the last row of a table, appended in time order, before each of
    `bounds` (host times), by bisection (a table of setpoints is not read whole), among the rows
    before a torn tail; and how many rows that left out."""
    ds, _ = _columns(f, group, {"t_clock": ("f", 1), "t_host": ("f", 1)}, path)
    n, torn = group_extent(f[group], path)
    out: list[tuple[float, float] | None] = []
    for h in bounds:
        lo, hi = 0, n  # first row at or after h
        while lo < hi:
            mid = (lo + hi) // 2
            if float(_rows(ds["t_host"], mid, mid + 1, path)[0]) < h:
                lo = mid + 1
            else:
                hi = mid
        if lo == 0:
            out.append(None)
        else:
            tc = float(_rows(ds["t_clock"], lo - 1, lo, path)[0])
            out.append((tc, float(_rows(ds["t_host"], lo - 1, lo, path)[0])))
    return out, torn


def _durations(
    starts: list[tuple[float, float]],
    rows: list[tuple[float, float]],
    last_moves: list[tuple[float, float] | None],
) -> tuple[float, float]:
    """Clock and wall seconds summed over sessions: from each start to the latest of `rows`
    ((t_clock, t_host) of runtime events and postures) and of the setpoint last sent before the
    next session's start (`last_moves`)."""
    clock_s = wall_s = 0.0
    bounds = [h for _, h in starts[1:]] + [math.inf]
    for k, (c0, h0) in enumerate(starts):
        last_c, last_h = c0, h0
        candidates = [r for r in rows if h0 <= r[1] < bounds[k]]
        move = last_moves[k]
        if move is not None and h0 <= move[1]:
            candidates.append(move)
        for tc, th in candidates:
            last_c, last_h = max(last_c, tc), max(last_h, th)
        clock_s += last_c - c0
        wall_s += last_h - h0
    return clock_s, wall_s


def _calibrations(f: h5py.File, path: Path) -> tuple[Calibration, ...]:
    cal = f.get("calibration")
    if not isinstance(cal, h5py.Group):
        return ()
    out = []
    for name in sorted(cal.keys()):
        doc, why = _calibration_summary(f, f"calibration/{name}/summary")
        if doc is None:
            none = dict.fromkeys(("x", "y", "z", "phi"))
            out.append(Calibration(name, "?", 0, 0, none, none, None, why))
            continue

        def rms(k: str, doc: dict[str, Any] = doc) -> dict[str, float | None]:
            v = doc.get(k)
            if not isinstance(v, dict):
                return dict.fromkeys(("x", "y", "z", "phi"))
            return {c: _number(v.get(c)) for c in ("x", "y", "z", "phi")}

        out.append(
            Calibration(
                name,
                str(doc.get("method", "?")),
                int(_number(doc.get("n_postures")) or 0),
                int(_number(doc.get("n_holdout")) or 0),
                rms("rms_before"),
                rms("rms_after"),
                rms("holdout_rms_after") if doc.get("holdout_rms_after") else None,
            )
        )
    return tuple(out)


def _calibration_summary(f: h5py.File, key: str) -> tuple[dict[str, Any] | None, str]:
    """The JSON document of `daq identify --json` that `--save` stored, or None and why not."""
    try:
        ds = f.get(key)
        if not isinstance(ds, h5py.Dataset) or ds.shape != () or ds.dtype.kind not in "OS":
            return None, f"/{key} is missing or not a scalar string"
        value = ds[()]
        doc = json.loads(value.decode("utf-8") if isinstance(value, bytes) else str(value))
    except (*H5_ERRORS, UnicodeDecodeError, json.JSONDecodeError) as exc:
        return None, f"/{key} cannot be read ({h5_reason(exc)})"
    if not isinstance(doc, dict):
        return None, f"/{key} is not a JSON object"
    return doc, ""


def _number(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def _not_daq_run(open_for_writing: bool, calibrations: tuple[Calibration, ...]) -> RunSummary:
    return RunSummary(
        daq_run=False,
        planned=None,
        completed=0,
        valid=0,
        skipped={},
        retried=0,
        retries=0,
        windows=0,
        faults={},
        actions={},
        health={},
        sessions=0,
        clock_s=math.nan,
        wall_s=math.nan,
        stepped=False,
        clock_ratio=math.nan,
        state=None,
        open_for_writing=open_for_writing,
        last_row_t_host=None,
        calibrations=calibrations,
    )


def _clock_of(f: h5py.File) -> tuple[bool, float]:
    """Whether the run was on the stepped clock (its `wall_map`), and its `clock_ratio`; a
    missing or unreadable attribute tells nothing (False, nan)."""
    try:
        stepped = bool(json.loads(f.attrs.get("wall_map", "{}")).get("stepped", False))
    except (TypeError, ValueError, AttributeError):
        stepped = False
    ratio = f.attrs.get("clock_ratio", math.nan)
    ratio = float(ratio) if isinstance(ratio, float | int | np.floating | np.integer) else math.nan
    return stepped, ratio


def _summary(path: Path) -> RunSummary:
    with open_run_file(path) as f:
        open_for_writing = bool(f.swmr_mode)
        source = f.attrs.get("source")
        source = source.decode("utf-8", "replace") if isinstance(source, bytes) else source
        calibrations = _calibrations(f, path)
        if source != "daq run":
            return _not_daq_run(open_for_writing, calibrations)
        planned = f.attrs.get("planned")
        planned = int(planned) if isinstance(planned, int | np.integer) else None
        state = f.attrs.get("state")
        state = state.decode("utf-8", "replace") if isinstance(state, bytes) else state
        stepped, ratio = _clock_of(f)
        cols, n = _columns(
            f,
            "postures",
            {
                "valid": ("b", 1),
                "retries": ("iu", 1),
                "quality": ("S", 1),
                "t_clock": ("f", 1),
                "t_host": ("f", 1),
            },
            path,
        )
        n = min(n, posture_count(f["postures"], path))  # (less a posture torn when killed)
        p = {name: _rows(d, 0, n, path) for name, d in cols.items()}
        ev = _events(f, path)
        bounds = [h for _, h in ev.starts[1:]] + [math.inf]
        last_moves, torn_moves = _last_of_sessions(f, "trajectory", bounds, path)
    skipped: collections.Counter[str] = collections.Counter()
    for q, v in zip(_texts(p["quality"]), p["valid"], strict=True):
        if not v:  # `skip:KIND,KIND...`
            skipped.update({k for k in q.partition(":")[2].split(",") if k} or {"?"})
    postures = list(zip(p["t_clock"].tolist(), p["t_host"].tolist(), strict=True))
    clock_s, wall_s = _durations(ev.starts, [*ev.runtime, *postures], last_moves)
    hosts = [h for _, h in [*ev.runtime, *postures]] + [m[1] for m in last_moves if m]
    return RunSummary(
        daq_run=True,
        planned=planned,
        completed=n,
        valid=int(np.sum(p["valid"])),
        skipped=dict(skipped),
        retried=int(np.sum(p["retries"] > 0)),
        retries=ev.retries,
        windows=sum(ev.actions.values()),
        faults=dict(ev.faults),
        actions=dict(ev.actions),
        health=dict(ev.health),
        sessions=len(ev.starts),
        clock_s=clock_s,
        wall_s=wall_s,
        stepped=stepped,
        clock_ratio=ratio,
        state=state if isinstance(state, str) else None,
        open_for_writing=open_for_writing,
        last_row_t_host=max(hosts) if hosts else None,
        calibrations=calibrations,
        torn={k: v for k, v in (("events", ev.torn), ("trajectory", torn_moves)) if v},
    )


def summarise(path: str | Path) -> RunSummary:
    """The summary of a run file (read with the deadline of `daq.hdf5_guard`)."""
    return call_with_deadline(_summary, Path(path))
