"""A logged campaign run again without the rig: the frames and bytes it received go back through
the same drivers and the same runtime (health checks, settle detection, acquisition, averaging,
quality flags, fault policy), into a new run file marked as a replay of the original; then what
the replay did is compared with what the original did.

The campaign and its plan are the recorded ones (`daq.recorded_run`). Every transport of the
rig is replaced by one that plays its recorded traffic back (`drivers.replay_transport`), at the
recorded clock times and with the recorded frame stamps, on a clock that stamps as the original
run's did (its wall map is recorded in the run's `wall_map` attribute). At `speed = "max"` the
clock is stepped: a run recorded on the stepped clock is replayed exactly (the same posture
table, bit for bit). At a finite speed the records come when the real clock reaches their time,
late by the host's scheduling (measured and reported).

The replay ends with the recording: when every record has been delivered, the runtime has
STOP_FRACTION of the drivers' shortest stale limit to finish (in real time CATCH_UP_S more, for
the records it has not read yet). Past the recording's end nothing more is heard, so no silence
check can take the end for a silent device. A run cut short (by SIGKILL) replays the postures it
completed and stops where it stopped. In real time, a runtime that lags its records (a loaded
host) may see the recording end before its own end (on the way home after the last posture): it
is cut short there, and says so.

Compared, and reported in the replay file (`/replay`, JSON) and on the terminal: every dataset of
`/postures`, posture by posture (bit for bit, NaN equal to NaN); the frames the runtime sent,
against those the original sent (id and data in order, and the largest difference in time). Not
replayed: what the devices would have answered to different commands (a recording cannot react:
a changed pipeline that moves differently still gets the original's frames), a resumed run's
later sessions (the clock restarts with each; refused), a run recorded before the frame stamps
and the wall map were logged (refused: it cannot be replayed exactly).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from calib import InputError
from daq.campaign_run import Outcome, execute
from daq.hdf5_guard import call_with_deadline
from daq.recorded_run import RecordedCampaign
from daq.runfile import group_extent, growing_columns, posture_count, read_rows, torn_text
from daq.safe_write import atomic_output
from drivers.clock import Clock, ScaledClock
from drivers.replay_transport import Recorded, ReplayCan, ReplaySerial
from drivers.stepped import FixedWallMap, SteppedClock

log = logging.getLogger(__name__)

STOP_FRACTION = 0.5
CATCH_UP_S = 2.0  # wall seconds more, in real time, for a runtime that lags its records
SENT = 2  # the flags bit of a record sent by this host


@dataclasses.dataclass(frozen=True)
class Recording:
    """What a run file logged of its transports: received traffic to play back, and the frames
    the runtime sent (clock time, id, data), per transport; the clock's wall map."""

    received: dict[str, Recorded]
    sent: dict[str, list[tuple[float, int, bytes]]]
    wall_offset: float
    wall_speed: float
    stepped: bool
    start_clock: float  # when the original's runtime started (its /events "start")
    # rows left out at the end of a table for a torn tail (the chunk a killed writer was writing)
    left_out: dict[str, int] = dataclasses.field(default_factory=dict)


def read_recording(path: Path, transports: dict[str, str]) -> Recording:
    """The raw streams of `transports` (name -> "can" or "serial") in a run file."""
    return call_with_deadline(_read_recording, path, transports)


def _read_recording(path: Path, transports: dict[str, str]) -> Recording:
    received: dict[str, Recorded] = {}
    sent: dict[str, list[tuple[float, int, bytes]]] = {}
    with h5py.File(path, "r", swmr=True, libver=("v110", "v114")) as f:
        if "wall_map" not in f.attrs:
            raise InputError(
                str(path), "wall_map", "missing: recorded before replays could be exact"
            )
        wm = json.loads(f.attrs["wall_map"])
        start_clock = 0.0
        left_out: dict[str, int] = {}
        resumed = f.attrs.get("resumed")
        if isinstance(resumed, int | np.integer) and resumed > 0:
            raise InputError(str(path), "/events", "a resumed run cannot be replayed")
        if "events/kind" in f and "events/t_clock" in f:
            # the rows before a torn tail (the chunk a killed writer was writing)
            n, torn = group_extent(f["events"], path)
            if torn:
                left_out["events"] = torn
                if resumed is None:  # (a file from before the attribute: its events tell)
                    raise InputError(
                        str(path),
                        "/events",
                        f"{torn_text('events', torn)}: whether the run was resumed cannot be "
                        "told, and a resumed run cannot be replayed",
                    )
            kinds = read_rows(f["events/kind"], n, path)
            starts = np.flatnonzero(kinds == b"start")
            if starts.size:
                start_clock = float(f["events/t_clock"][int(starts[0])])
            if b"resume" in set(kinds.tolist()):
                raise InputError(str(path), "/events", "a resumed run cannot be replayed")
        for name, kind in transports.items():
            key = f"raw/{kind}/{name}"
            if key not in f:
                raise InputError(str(path), "/" + key, "missing: no traffic was recorded")
            g = f[key]
            # the rows every column has (a writer killed between two columns' writes, a column
            # per turn of its loop, leaves the later ones shorter) before a torn tail
            n, torn = group_extent(g, path)
            if torn:
                left_out[key] = torn
            cols = {c: read_rows(g[c], n, path) for c in g}
            if kind == "can" and "stamp" not in cols:
                raise InputError(str(path), f"/{key}/stamp", "missing: frames without stamps")
            flags = cols.get("flags", np.zeros(len(cols["t_clock"]), dtype=np.uint8))
            rx = (flags & SENT) == 0
            if kind == "can":
                data = [bytes(d[:n]) for d, n in zip(cols["data"], cols["dlc"], strict=True)]
                payload = np.array(cols["data"][rx], dtype=np.uint8).reshape(-1, 8)
                payload[np.arange(8) >= np.minimum(cols["dlc"][rx], 8)[:, None]] = 0
                received[name] = Recorded(
                    t_clock=cols["t_clock"][rx],
                    t_host=cols["t_host"][rx],
                    data=[d for d, r in zip(data, rx, strict=True) if r],
                    ids=cols["id"][rx],
                    stamps=cols["stamp"][rx],
                    extended=(flags[rx] & 1).astype(bool),
                    payload=payload,
                )
                sent[name] = [
                    (float(t), int(i), d)
                    for t, i, d, r in zip(cols["t_clock"], cols["id"], data, rx, strict=True)
                    if not r
                ]
            else:
                data = [bytes(d[:n]) for d, n in zip(cols["data"], cols["length"], strict=True)]
                received[name] = Recorded(
                    t_clock=cols["t_clock"][rx],
                    t_host=cols["t_host"][rx],
                    data=[d for d, r in zip(data, rx, strict=True) if r],
                )
                sent[name] = []
    return Recording(
        received,
        sent,
        float(wm["offset"]),
        float(wm["speed"]),
        bool(wm.get("stepped")),
        start_clock,
        left_out,
    )


def replay_clock(recording: Recording, speed: float | str) -> Clock:
    """The replay's clock (on the running loop): stepped for "max", else real time scaled by
    `speed`; either stamps frames as the original run's clock did."""
    wall = (recording.wall_offset, recording.wall_speed)
    if speed == "max":
        # setting up takes no clock time here: the clock reads, from the start, the time the
        # original's runtime started (0 for an original on the stepped clock, which set up in
        # no time either), so that the drivers do not wait through the original's set-up
        return SteppedClock(wall=wall, start=recording.start_clock)
    clock = ReplayClock(float(speed))
    clock.restart_at(recording.start_clock)
    clock.wall_map = FixedWallMap(clock, *wall)
    return clock


class ReplayClock(ScaledClock):
    """Real time scaled by `speed`, that can be set to read a given time (the original's, when
    the replay's runtime starts: setting up took the original no time, or another time)."""

    wall_map: Any

    def restart_at(self, t_clock: float) -> None:
        self._t0 = time.monotonic() - t_clock / self.speed


class _Start:
    """A run observer that, when the replay's runtime starts, sets the clock to the time the
    original's started and lets the recorded traffic begin (on a loop that is not stepped)."""

    def __init__(self, clock: ReplayClock, at: float, players: dict[str, Any]) -> None:
        self.clock, self.at, self.players = clock, at, players
        self.begun = False

    def on_event(self, event: Any) -> None:
        if event["kind"] == "start" and not self.begun:
            self.begun = True
            self.clock.restart_at(self.at)
            for p in self.players.values():
                assert p.begin is not None
                p.begin.set()

    def on_posture(self, row: Any, progress: Any) -> None:
        pass


@dataclasses.dataclass
class ReplayOutcome:
    """What a replay did: the run's outcome, its transports (with what they were sent and how
    late they delivered), whether the recording ran out before the runtime finished."""

    outcome: Outcome | None
    players: dict[str, ReplayCan | ReplaySerial]
    cut_short: bool
    wall_s: float


async def replay(
    recorded: RecordedCampaign,
    original: Path,
    out: Path,
    speed: float | str,
    recording: Recording,
    on_progress: Callable[[Any], None] | None = None,
) -> ReplayOutcome:
    """Replay `original` (whose campaign is `recorded`, whose raw streams are `recording`:
    `read_recording`) into `out` (see the module's docstring)."""
    campaign = recorded.campaign
    clock = replay_clock(recording, speed)
    players: dict[str, ReplayCan | ReplaySerial] = {}
    made = asyncio.Event()  # a transport was made (execute makes them when it connects)

    def make_transport(name: str, spec: Any, clk: Clock) -> ReplayCan | ReplaySerial:
        cls = ReplayCan if spec.kind == "can" else ReplaySerial
        players[name] = cls(name, recording.received[name], clk)
        players[name].heard_gaps = recording.stepped
        made.set()
        if isinstance(clock, ReplayClock):
            players[name].begin = asyncio.Event()
        return players[name]

    observers = []
    if isinstance(clock, ReplayClock):
        observers.append(_Start(clock, recording.start_clock, players))

    attrs = {
        "source": "daq replay",
        "replay_of": str(original),
        "replay_speed": str(speed),
    }
    wall0 = time.monotonic()
    task = asyncio.ensure_future(
        execute(
            campaign,
            recorded.plan,
            out,
            rest=recorded.rest,
            on_progress=on_progress,
            clock=clock,
            make_transport=make_transport,
            attrs=attrs,
            observers=observers,
        )
    )
    cut_short = False
    try:
        ended = asyncio.ensure_future(_all_done(players, len(recording.received), made))
        await asyncio.wait({task, ended}, return_when=asyncio.FIRST_COMPLETED)
        if not task.done():
            grace = STOP_FRACTION * _shortest_stale_limit(players, default=0.02) / clock.speed
            if not isinstance(clock, SteppedClock):
                grace += CATCH_UP_S  # the runtime still reading records delivered late
            try:
                await asyncio.wait_for(asyncio.shield(task), grace)
            except TimeoutError:
                cut_short = True
                task.cancel()
        ended.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await ended
        try:
            outcome = await task
        except asyncio.CancelledError:
            if not cut_short:
                raise
            outcome = None
    except BaseException:
        task.cancel()
        with contextlib.suppress(BaseException):
            await task
        raise
    return ReplayOutcome(outcome, players, cut_short, time.monotonic() - wall0)


async def _all_done(players: dict[str, Any], count: int, made: asyncio.Event) -> None:
    """Every one of the `count` players made, and every record of each delivered."""
    while len(players) < count:
        made.clear()
        await made.wait()
    for p in list(players.values()):
        await p.done.wait()


def _shortest_stale_limit(players: dict[str, Any], default: float) -> float:
    """The shortest stale limit (clock s) of the drivers on the replayed transports: within it,
    no silence check can fire."""
    limits = [
        float(getattr(h, "stale_limit", math.inf))
        for p in players.values()
        for h in p.subscribers.unique()
    ]
    limits = [x for x in limits if math.isfinite(x) and x > 0]
    return min(limits) if limits else default


# -- comparing the replay with the original ----------------------------------------------------


def compare_postures(original: Path, replayed: Path) -> dict[str, Any]:
    """Posture by posture, every dataset of `/postures` of both files (bit for bit; a NaN equals
    a NaN): how many compared, which differ and in what."""
    return call_with_deadline(_compare_postures, original, replayed)


def _compare_postures(original: Path, replayed: Path) -> dict[str, Any]:
    with (
        h5py.File(original, "r", swmr=True, libver=("v110", "v114")) as fa,
        h5py.File(replayed, "r", swmr=True, libver=("v110", "v114")) as fb,
    ):
        (na, a), (nb, b) = (
            _posture_rows(fa["postures"], original),
            _posture_rows(fb["postures"], replayed),
        )
        names = sorted(set(a) | set(b))
        n = min(na, nb)
        differ: dict[int, list[str]] = {}
        missing = [k for k in names if k not in a or k not in b]
        for k in names:
            if k in missing:
                continue
            x, y = a[k][:n], b[k][:n]
            same = _same_rows(x, y)
            for i in np.flatnonzero(~same):
                differ.setdefault(int(i), []).append(k)
    return {
        "original": na,
        "replayed": nb,
        "compared": n,
        "identical": n - len(differ),
        "differ": [{"posture": i, "datasets": ks} for i, ks in sorted(differ.items())],
        "datasets_missing": missing,
    }


def _posture_rows(g: h5py.Group, path: Path) -> tuple[int, dict[str, np.ndarray]]:
    """How many postures were completed (`posture_count`, as `read_run` counts them: a posture
    a killed writer was writing is left out), and their rows of every dataset of `/postures`."""
    n = posture_count(g, path)
    return n, {k: read_rows(v, n, path) for k, v in growing_columns(g).items()}


def _same_rows(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Row by row, whether two arrays hold the same bits (NaN payloads aside: NaN == NaN)."""
    if x.shape != y.shape or x.dtype != y.dtype:
        return np.zeros(len(x), dtype=bool)
    if not len(x):
        return np.zeros(0, dtype=bool)
    if x.dtype.kind == "f":
        eq = (x == y) | (np.isnan(x) & np.isnan(y))
        eq &= np.signbit(x) == np.signbit(y)
    else:
        eq = x == y
    return eq.reshape(len(x), -1).all(axis=1) if eq.ndim > 1 else eq


def compare_commands(
    logged: dict[str, list[tuple[float, int, bytes]]], players: dict[str, Any]
) -> dict[str, Any]:
    """The frames the runtime sent against those the original sent, per transport: counts, the
    first that differs in id or data, and the largest difference in clock time among the rest."""
    out: dict[str, Any] = {}
    for name, player in players.items():
        then = logged.get(name, [])
        if player.kind == "can":
            now = [(t, int(m.arbitration_id), bytes(m.data)) for t, m in player.sent]
        else:
            now = [(t, -1, bytes(d)) for t, d in player.sent]
        first = None
        for k, (x, y) in enumerate(zip(then, now, strict=False)):
            if x[1:] != y[1:]:
                first = k
                break
        if first is None and len(then) != len(now):
            first = min(len(then), len(now))
        same = then[:first] if first is not None else then
        dt = [abs(x[0] - y[0]) for x, y in zip(same, now, strict=False)]
        out[name] = {
            "logged": len(then),
            "replayed": len(now),
            "first_difference": first,
            # the frames up to the shorter sequence's end are the same: only one went on longer
            "prefix": first is not None and first == min(len(then), len(now)),
            "max_time_difference_s": max(dt) if dt else 0.0,
        }
    return out


def lateness(players: dict[str, Any]) -> dict[str, float]:
    """How late the records were delivered (clock s): p50, p99, max over every transport."""
    late = np.concatenate([np.asarray(p.lateness, dtype=float) for p in players.values()] or [[]])
    if not late.size:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    return {
        "p50": float(np.percentile(late, 50)),
        "p99": float(np.percentile(late, 99)),
        "max": float(late.max()),
    }


def compare_calibrations(original: Path, replayed: Path) -> dict[str, Any] | None:
    """The latest identified parameters of both files, if both have one: the largest absolute
    difference and whether they are identical."""
    return call_with_deadline(_compare_calibrations, original, replayed)


def _latest(f: h5py.File) -> tuple[list[str], np.ndarray] | None:
    top = f.get("calibration")
    if top is None or "latest" not in top.attrs:
        return None
    g = top[top.attrs["latest"]]
    names = [n.decode() if isinstance(n, bytes) else str(n) for n in g["names"][()]]
    return names, np.asarray(g["identified"][()], dtype=float)


def _compare_calibrations(original: Path, replayed: Path) -> dict[str, Any] | None:
    with (
        h5py.File(original, "r", swmr=True, libver=("v110", "v114")) as fa,
        h5py.File(replayed, "r", swmr=True, libver=("v110", "v114")) as fb,
    ):
        a, b = _latest(fa), _latest(fb)
    if a is None or b is None:
        return None
    if a[0] != b[0]:
        return {"identical": False, "max_abs_difference": math.inf, "parameters": len(a[0])}
    diff = np.abs(a[1] - b[1])
    return {
        "identical": bool(np.array_equal(a[1], b[1])),
        "max_abs_difference": float(np.nanmax(diff)) if diff.size else 0.0,
        "parameters": len(a[0]),
    }


def save_summary(path: Path, summary: dict[str, Any]) -> None:
    """The comparison in the replay file, as `/replay` (JSON text); all or nothing, through the
    one safe writer (the file is copied, extended, fsynced and renamed over itself)."""
    with atomic_output(path, copy_from=path) as tmp, h5py.File(tmp, "r+") as f:
        if "replay" in f:
            del f["replay"]
        f.create_dataset("replay", data=json.dumps(summary, indent=1))
