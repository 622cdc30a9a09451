"""A campaign from its plan to its run file: connect, lay out the recorder, execute, close.

`execute` is the one coroutine `daq run` (new or resumed) calls. It connects to the rig of the
resolved campaign (the backend chosen there alone), records the plan, the campaign and the rig
as text, then lets the runtime measure every posture not yet in the file, and finally drives the
robot home when the plan returns there. Whatever stops it (SIGINT, SIGTERM, a fault whose policy
aborts), the recorder is closed at a posture boundary and the rig is disconnected, so the file is
complete up to the last posture and resumable.

The plan is stored as growable tables (`/plan/postures`, `/plan/setpoints`) rather than fixed
datasets, because SWMR allows no new dataset once writing has begun. Not handled here: the
identification at the end (the command does it on the closed file), progress display.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import fcntl
import functools
import json
import logging
import math
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import h5py
import numpy as np

from calib import InputError, inverse_kinematics
from daq import __version__, collector
from daq.boundary import CommandFaultError
from daq.campaign import Campaign
from daq.fault_policy import FaultPolicy, Rule
from daq.hdf5_guard import call_with_deadline
from daq.observers import RunObserver
from daq.recorder import Column, Layout, Recorder, can_columns, event_columns, serial_columns
from daq.recovery import approach
from daq.run_control import RunControl
from daq.runfile import RunData, read_rows, read_run, table_extent, torn_text
from daq.runtime import (
    POSTURE_COLUMNS,
    CampaignRuntime,
    Guard,
    Move,
    Progress,
    RuntimeOptions,
    Settle,
    roles_from_drivers,
)
from drivers.clock import Clock, wall_map
from sequencer.plan import Plan

if TYPE_CHECKING:
    from daq.rig_runtime import TransportFactory

log = logging.getLogger(__name__)

PLAN_POSTURE_COLUMNS = [
    Column("stage", "S8"),
    Column("source", "i8"),
    Column("pose", "f8", (6,), "m,m,m,rad,rad,rad"),
    Column("sliders", "f8", (6,), "m"),
]
PLAN_SETPOINT_COLUMNS = [
    Column("move", "i8"),
    Column("t", "f8", (), "s"),
    Column("sliders", "f8", (6,), "m"),
]
TRAJECTORY_COLUMNS = [
    Column("t_clock", "f8", (), "s"),
    Column("t_host", "f8", (), "s"),
    Column("move", "i8"),
    Column("sliders", "f8", (6,), "m"),
    Column("kind", "S16"),  # setpoint, hold, retreat, again, approach
]


def moves_of(plan: Plan, offset: int = 0) -> list[Move]:
    """The runtime's moves: move k ends at posture k; a last move returns home if planned.
    `offset`: the plan's first posture's index in the campaign (an adaptive second stage)."""
    mv = plan.moves
    starts = inverse_kinematics(plan.model, mv.start)
    out = []
    for k in range(len(mv)):
        a, b = int(mv.setpoint_offsets[k]), int(mv.setpoint_offsets[k + 1])
        pose = plan.poses[k] if k < len(plan) else mv.end[k]
        t, q = mv.setpoint_time[a:b], mv.setpoint_sliders[a:b]
        out.append(Move(offset + k, np.asarray(pose), t, q, starts[k]))
    return out


def plan_rows(plan: Plan, offset: int = 0) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The plan as rows of `/plan/postures` and `/plan/setpoints` (moves counted from `offset`,
    the index of the plan's first posture in the campaign)."""
    postures = [
        {"stage": plan.stage, "source": int(s), "pose": p, "sliders": q}
        for p, q, s in zip(plan.poses, plan.sliders, plan.source, strict=True)
    ]
    move = plan.moves.move_of_setpoint() + offset
    setpoints = [
        {"move": int(m), "t": float(t), "sliders": q}
        for m, t, q in zip(move, plan.moves.setpoint_time, plan.moves.setpoint_sliders, strict=True)
    ]
    return postures, setpoints


def runtime_options(campaign: Campaign) -> RuntimeOptions:
    """The runtime's options from the resolved campaign."""
    s = campaign.spec
    tol = s.settle.tolerance
    tolerances = {f"slider{i}": tol.sliders for i in range(1, 7)}
    tolerances.update(lvdt=tol.lvdt, alpha=tol.alpha, beta=tol.beta, phi=tol.phi)
    rules = {kind: Rule(r.action, r.retries, r.then) for kind, r in s.faults.rules().items()}
    policy = FaultPolicy(rules=rules, pause_timeout_s=s.faults.pause_timeout)
    g = campaign.nominal
    w = s.workspace
    guard = Guard(
        lvdt_limit=g.lvdt_range - 0.25 * w.lvdt_margin,
        tilt_limit=math.radians(w.tilt_limit_deg + 2.0),
    )
    return RuntimeOptions(
        settle=Settle(
            mode=s.settle.mode,
            window_s=s.settle.window,
            tolerances=tolerances,
            timeout_s=s.settle.timeout,
            delay_s=s.settle.delay,
        ),
        acquire_s=campaign.acquire_duration,
        policy=policy,
        guard=guard,
    )


def rig_text(campaign: Campaign) -> str:
    """The campaign's rig as a rig file (TOML), as it was validated."""
    import tomli_w

    return tomli_w.dumps(campaign.rig.spec.model_dump(mode="python", exclude_none=True))


def layout(campaign: Campaign, transports: dict[str, str], truth: str | None) -> Layout:
    """The run file's layout for this campaign (`transports`: name -> "can" or "serial")."""
    strings = {
        "model/nominal": campaign.nominal.dumps(),
        "campaign": campaign.text(),
        "rig": rig_text(campaign),
    }
    if truth is not None:
        strings["sim/truth"] = truth
    tables: dict[str, list[Column]] = {
        "events": event_columns(),
        "trajectory": TRAJECTORY_COLUMNS,
        "plan/postures": PLAN_POSTURE_COLUMNS,
        "plan/setpoints": PLAN_SETPOINT_COLUMNS,
    }
    for name, kind in transports.items():
        tables[f"raw/{kind}/{name}"] = can_columns() if kind == "can" else serial_columns()
    attrs = {
        "source": "daq run",
        "software": f"hexdaq {__version__}",
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "campaign_name": campaign.spec.campaign.name,
        "campaign_path": str(campaign.path.resolve()),
        "backend": campaign.rig.spec.backend,
        "planned": 0,
        "state": "running",
        "clock_ratio": math.nan,
        "sim_counts": "{}",
        "resumed": 0,  # how many times the run was resumed (a replay refuses a resumed run)
    }
    return Layout(strings=strings, posture_columns=POSTURE_COLUMNS, tables=tables, attrs=attrs)


@dataclasses.dataclass
class Outcome:
    """What `execute` did: postures in the file, how many valid, the final progress."""

    path: Path
    planned: int
    progress: Progress
    clock_s: float
    wall_s: float


async def execute(
    campaign: Campaign,
    plan: Plan,
    out: Path,
    *,
    resume: bool = False,
    rest: Plan | None = None,
    on_progress: Callable[[Progress], None] | None = None,
    observers: Sequence[RunObserver] = (),
    control: RunControl | None = None,
    clock: Clock | None = None,
    make_transport: TransportFactory | None = None,
    attrs: dict[str, Any] | None = None,
) -> Outcome:
    """Measure the plan's postures not yet in `out` (all of them for a new run). For an adaptive
    campaign `plan` is its first stage; `rest` its second when a resumed run has it already (else
    it is planned after the first stage, on the intermediate identification, and recorded).

    `clock` and `make_transport` replace the rig's own (a replay's, `daq.replay`); `attrs`
    are root attributes of a new run file beside (or instead of) those of `layout`."""
    from daq.rig_runtime import connect
    from daq.simulated import truth_text

    total = campaign.spec.postures.count if plan.stage == "first" else len(plan)
    recorded = read_run(out) if resume else None  # read once, before the recorder opens it
    prior = (
        _first_stage_rows(recorded, len(plan))
        if recorded is not None and plan.stage == "first"
        else []
    )
    prior_valid = int(np.sum(recorded.valid)) if recorded is not None else 0
    conn = await connect(campaign.rig, clock, make_transport=make_transport)
    stack = contextlib.ExitStack()
    locks: list[int] = []
    rec: Recorder | None = None
    runtime: CampaignRuntime | None = None
    sim_start: dict[str, Any] | None = None
    watch: asyncio.Task[None] | None = None
    behind: BehindWatch | None = None
    wall0, clock0 = time.monotonic(), conn.clock.now()
    skipped0 = conn.sim_skipped()
    try:
        kinds = {n: d.driver for n, d in campaign.rig.spec.devices.items()}
        roles = roles_from_drivers(conn.drivers, kinds)
        transports = {n: t.kind for n, t in campaign.rig.spec.transports.items()}
        lay = layout(campaign, transports, truth_text(campaign.rig))
        lay = dataclasses.replace(lay, attrs={**lay.attrs, **(attrs or {})})
        if resume:
            # another daq run writing it holds the lock: refused before anything is touched
            os.close(lock_run_file(out))
            rec = Recorder.reopen(out, lay)
            resumed = rec.f.attrs.get("resumed", 0)
            rec.set_attr(
                "resumed", int(resumed) + 1 if isinstance(resumed, int | np.integer) else 1
            )
        else:
            rec = Recorder.create(out, lay)
            _record_plan(rec, plan)
            rec.set_attr("planned", total)
            rec.set_attr("wall_map", json.dumps(_wall_map_of(conn.clock)))
        locks.append(lock_run_file(out))  # held while this run writes the file
        done = rec.n_postures
        runtime = CampaignRuntime(
            conn,
            roles,
            rec,
            runtime_options(campaign),
            on_progress=on_progress,
            approach=functools.partial(approach, plan),
            observers=observers,
            control=control,
        )
        runtime.progress.done = done
        runtime.keep_rows = len(plan) if plan.stage == "first" else 0
        runtime.progress.valid = prior_valid
        runtime.progress.total = total
        await runtime.start()
        # what is built by now lives as long as the run (`daq.collector`)
        stack.enter_context(collector.frozen())
        sim_start = conn.sim.counts() if conn.sim is not None else None
        if conn.sim is not None:
            behind = BehindWatch(conn.sim.rig, runtime)
            watch = asyncio.get_running_loop().create_task(behind.watch())
        if resume:
            runtime.event("resume", "runtime", f"continuing at posture {done + 1}")
        moves = moves_of(plan)
        if done < len(plan):
            # a resumed run's first move begins with an approach from wherever the axes stand
            await runtime.run(moves[done : len(plan)], last=plan.stage != "first")
        if plan.stage == "first":
            if rest is None:
                rest = await _plan_second_stage(campaign, plan, [*prior, *runtime.rows], runtime)
                _record_plan(rec, rest, offset=len(plan))
            runtime.approach = functools.partial(approach, rest)
            moves = moves_of(rest, offset=len(plan))
            first = max(done - len(plan), 0)
            await runtime.run(moves[first : len(rest)])
            moves = moves[len(rest) :]  # home, when the campaign returns there
        else:
            moves = moves[len(plan) :]
        for home in moves:
            if not await runtime.travel(home):
                log.warning("the axes did not report in position at home; every posture is kept")
        rec.set_attr("state", "complete")
        return Outcome(
            out, total, runtime.progress, conn.clock.now() - clock0, time.monotonic() - wall0
        )
    except BaseException:
        if rec is not None:
            _set(rec, "state", "stopped")
        raise
    finally:
        stack.close()
        if watch is not None:
            watch.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await watch
        if behind is not None:
            behind.check()  # what was given up since the last look, however short the run
        if runtime is not None:
            await runtime.stop()
        if rec is not None and sim_start is not None:
            counts = {"start": sim_start, "end": conn.sim.counts()}
            _set(rec, "sim_counts", json.dumps(counts))
        if rec is not None:
            wall = time.monotonic() - wall0
            # what the rig achieved: clock time less what an in-process simulator gave up
            clock = conn.clock.now() - clock0 - (conn.sim_skipped() - skipped0)
            _set(rec, "clock_ratio", clock / wall if wall > 0 else math.nan)
            rec.close()
        for fd in locks:
            os.close(fd)
        await conn.close()


def _wall_map_of(clock: Any) -> dict[str, Any]:
    """What a replay needs to stamp as this run did: the clock's wall map (wall time at clock
    0, clock seconds a wall second) and whether the clock was stepped."""
    return {
        "offset": wall_map(clock).wall_of(0.0),
        "speed": float(clock.speed),
        "stepped": bool(getattr(clock, "stepped", False)),
    }


class BehindWatch:
    """An in-process simulated rig on a scaled clock that gives up backlog (the host cannot hold
    the speed) says so in the run: a `behind` event with the clock seconds not simulated, each
    time more were given up. `watch` looks every `period` wall seconds; the run calls `check`
    once more at its end, so a run shorter than a period is not silent."""

    def __init__(self, sim_rig: Any, runtime: CampaignRuntime, period: float = 1.0) -> None:
        self.sim_rig = sim_rig
        self.runtime = runtime
        self.period = period
        self.seen = 0.0

    def check(self) -> None:
        skipped = float(self.sim_rig.skipped)
        if skipped > self.seen:
            self.runtime.event(
                "behind",
                "sim",
                f"{skipped - self.seen:.3f} s of clock time not simulated "
                f"({skipped:.3f} s in all): the host cannot hold the clock's speed",
            )
            self.seen = skipped

    async def watch(self) -> None:
        while True:
            await asyncio.sleep(self.period)
            self.check()


def _record_plan(rec: Recorder, plan: Plan, offset: int = 0) -> None:
    """The plan's rows (`plan_rows`) into the run file, as blocks of columns: a row dictionary
    per setpoint held the loop for about 100 ms at the default campaign's 36,000 setpoints."""
    rec.add_block(
        "plan/postures",
        {"stage": plan.stage, "source": plan.source, "pose": plan.poses, "sliders": plan.sliders},
    )
    rec.add_block(
        "plan/setpoints",
        {
            "move": plan.moves.move_of_setpoint() + offset,
            "t": plan.moves.setpoint_time,
            "sliders": plan.moves.setpoint_sliders,
        },
    )
    rec.maybe_flush()


def _first_stage_rows(run: RunData, k: int) -> list[dict[str, Any]]:
    """The first `k` posture rows a resumed adaptive run recorded (fewer if it has fewer)."""
    m = run.measurements
    n = min(k, len(run.valid))
    return [
        {
            "joints": m.joints[i],
            "lvdt": m.lvdt[i],
            "alpha": m.alpha[i],
            "beta": m.beta[i],
            "phi": m.phi[i],
            "pose_cmd": m.pose_cmd[i] if m.pose_cmd is not None else np.zeros(6),
            "valid": bool(run.valid[i]),
        }
        for i in range(n)
    ]


async def _plan_second_stage(
    campaign: Campaign, first: Plan, rows: list[dict[str, Any]], runtime: CampaignRuntime
) -> Plan:
    """The intermediate identification and the second stage, in a named thread (the loop goes
    on serving the rig meanwhile); a failure stops the run (exit 3, data kept)."""
    from calib import IdentificationError
    from daq.adapt import first_stage_measurements, second_stage
    from drivers.connect import call_in_thread
    from sequencer import PlanError

    m, valid = first_stage_measurements(rows[: len(first)])
    runtime.event("adapt", "runtime", f"identifying on {int(valid.sum())} first-stage postures")
    try:
        rest = await call_in_thread(
            lambda: second_stage(campaign, first, m, valid),
            name="adapt-identify",
            timeout=600.0,
            discard=lambda _: None,
        )
    except (IdentificationError, PlanError, TimeoutError) as exc:
        runtime.event("fault", "runtime", f"adapt: {exc}")
        raise CommandFaultError(
            f"postures.adapt: the second stage could not be planned ({exc}); data kept"
        ) from None
    runtime.event("adapt", "runtime", f"second stage: {len(rest)} postures on the updated model")
    return rest


def lock_run_file(path: Path) -> int:
    """Take an exclusive POSIX record lock on a run file for as long as this run writes it;
    returns the descriptor to close. A file another `daq run` holds is refused (exit 2): two
    writers would lose postures, and on hardware two processes would command one robot.
    (POSIX record locks are independent of the flock locks HDF5 takes itself.)"""
    try:
        fd = os.open(path, os.O_RDWR)
    except OSError as exc:
        raise InputError(str(path), "", f"cannot be locked: {exc.strerror or exc}") from None
    try:
        fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise InputError(str(path), "", "is being written by another daq run") from None
    return fd


def _set(rec: Recorder, key: str, value: Any) -> None:
    try:
        rec.set_attr(key, value)
    except Exception:  # a closing file must still be closed; the attribute is informative
        log.warning("could not set %s on the run file", key)


def recorded_plan(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The plan a run file recorded: poses (N, 6), setpoint move indices and sliders (read with
    the deadline of `daq.hdf5_guard`)."""
    return call_with_deadline(_recorded_plan, path)


def _recorded_plan(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    with h5py.File(path, "r", swmr=True, libver=("v110", "v114")) as f:
        try:
            pose, move, sliders = (
                f["plan/postures/pose"],
                f["plan/setpoints/move"],
                f["plan/setpoints/sliders"],
            )
        except KeyError:
            raise InputError(str(path), "/plan", "missing: not a run file of daq run") from None
        # the rows every column has (a writer killed between two columns' writes); a torn
        # tail (the chunk a killed writer was writing) leaves the plan incomplete
        rows = {}
        for table, columns in (
            ("plan/postures", {"pose": pose}),
            ("plan/setpoints", {"move": move, "sliders": sliders}),
        ):
            n, torn = table_extent(columns)
            if torn:
                raise InputError(str(path), "/" + table, torn_text(table, torn) + ": incomplete")
            rows.update({k: read_rows(ds, n, path) for k, ds in columns.items()})
        return rows["pose"], rows["move"], rows["sliders"]


def recorded_text(path: Path, key: str) -> str:
    """A scalar string a run file recorded (`campaign`, `rig`), read with the deadline of
    `daq.hdf5_guard`."""
    return call_with_deadline(_recorded_text, path, key)


def _recorded_text(path: Path, key: str) -> str:
    with h5py.File(path, "r", swmr=True, libver=("v110", "v114")) as f:
        if key not in f or f[key].shape != ():
            raise InputError(str(path), "/" + key, "missing: not a run file of daq run")
        value = f[key][()]
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)
