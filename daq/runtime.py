"""The campaign runtime: posture by posture, move, wait, settle, acquire, judge, record.

For each planned posture:

1. stream the move's setpoints to the servo axes at their planned clock times, while a live
   guard watches the LVDT and the inclinometer: near either end of the LVDT or near a tilt limit
   it stops the motion where it is (the axes are commanded to their measured positions) and the
   posture is handled by the fault policy as a `GuardStop`;
2. wait until every axis reports in position (a timeout is an `InPositionTimeout`);
3. settle: `window` (every channel named in the tolerances is stable within its tolerance over a
   trailing window; a timeout is a `SettleTimeout`) or `delay`;
4. acquire every channel for the acquisition window: mean, standard deviation, count, min, max;
5. judge: a health event of any driver inside the settle-and-acquire window, or an invalid
   reading of a measured channel, is a fault of that window and goes to the fault policy (retry,
   skip, pause, abort); such a window is never recorded as valid;
6. record one posture row, flushed and fsynced (the recorder), with every event and raw frame.

Everything is in clock time (`drivers.clock`), so the same code drives a real rig, a scaled
simulation and a replay. The runtime owns no thread: transports' taps hand raw traffic over
through a deque that a task drains on the loop.

Not modelled here: planning (the `sequencer`), what a fault means physically (the drivers say
it), telemetry.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import inspect
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from daq.acquire import ChannelStats, ChannelWindow, all_stable
from daq.boundary import CommandFaultError
from daq.fault_policy import FaultPolicy
from daq.observers import Observers, RunObserver
from daq.raw_drain import RawDrain
from daq.recorder import Column, Recorder
from daq.run_control import RunControl
from drivers.clock import wall_map
from drivers.events import HealthEvent, Reading, ReadingBlock, Recovered, SequenceGap, Stale

log = logging.getLogger(__name__)

MEASURED = ("joints", "lvdt", "alpha", "beta", "phi")
DRAIN_SLICE = 256  # raw records moved to the recorder per turn of the loop by the periodic drain


@dataclasses.dataclass(frozen=True)
class Roles:
    """Which device and channel of the rig gives each measured quantity."""

    sliders: tuple[tuple[str, str], ...]  # six (device, channel)
    lvdt: tuple[str, str]
    alpha: tuple[str, str]
    beta: tuple[str, str]
    phi: tuple[str, str]
    servo: str  # the servo-axes device

    def measured(self) -> dict[str, tuple[str, str]]:
        out = {f"slider{i + 1}": dc for i, dc in enumerate(self.sliders)}
        out.update(lvdt=self.lvdt, alpha=self.alpha, beta=self.beta, phi=self.phi)
        return out


def roles_from_drivers(drivers: Mapping[str, Any], kinds: Mapping[str, str]) -> Roles:
    """The roles from the connected drivers (`kinds`: device name -> driver name)."""

    def device(kind: str) -> str:
        names = [d for d, k in kinds.items() if k == kind]
        if not names:
            raise CommandFaultError(f"the rig has no {kind} device, which a campaign needs")
        return names[0]

    enc = device("ds3002-encoder")
    sliders = tuple((enc, ch) for ch in drivers[enc].channels)
    if len(sliders) != 6:
        raise CommandFaultError(f"device {enc} has {len(sliders)} slider channels, expected 6")
    inc = device("ds2002-inclinometer")
    lvdt_kind = "pml1000-lvdt" if "pml1000-lvdt" in kinds.values() else "ds2002-lvdt-analog"
    lv = device(lvdt_kind)
    rot = device("ds3001-rotary")
    a, b = drivers[inc].channels[:2]
    return Roles(
        sliders=sliders,
        lvdt=(lv, drivers[lv].channels[0]),
        alpha=(inc, a),
        beta=(inc, b),
        phi=(rot, drivers[rot].channels[0]),
        servo=device("can-servo-axes"),
    )


READINGS_TIMEOUT_S = 2.0  # clock s to wait for the encoders to say where the axes stand


@dataclasses.dataclass(frozen=True)
class Move:
    """One planned move: the posture it ends at and its setpoints in time."""

    index: int
    pose_cmd: np.ndarray  # (6,) m, rad
    times: np.ndarray  # (M,) clock s from the move's start
    sliders: np.ndarray  # (M, 6) m
    start_sliders: np.ndarray | None = None  # (6,) m: where the move starts (not a setpoint)
    kind: str = "setpoint"  # what its commands are recorded as (/trajectory kind)


@dataclasses.dataclass(frozen=True)
class Settle:
    mode: str = "window"  # or "delay"
    window_s: float = 0.2
    tolerances: Mapping[str, float] = dataclasses.field(default_factory=dict)  # channel -> SI
    timeout_s: float = 5.0
    delay_s: float = 0.5


@dataclasses.dataclass(frozen=True)
class Guard:
    """The live guard's limits: stop when |lvdt| > lvdt_limit or a tilt > tilt_limit."""

    lvdt_limit: float  # m
    tilt_limit: float  # rad


@dataclasses.dataclass(frozen=True)
class RuntimeOptions:
    settle: Settle
    acquire_s: float
    policy: FaultPolicy
    guard: Guard
    in_position_timeout_s: float = 10.0
    poll_s: float = 0.01
    judge_delay_s: float = 0.1  # clock s after a window before it is judged


POSTURE_COLUMNS = [
    Column("plan_index", "i8"),
    Column("t_clock", "f8", (), "s"),
    Column("t_host", "f8", (), "s"),
    Column("settle_s", "f8", (), "s"),
    Column("retries", "i4"),
    Column("quality", "S64"),
    *[
        Column(
            f"std_{m}",
            "f8",
            (6,) if m == "joints" else (),
            "m" if m in ("joints", "lvdt") else "rad",
        )
        for m in MEASURED
    ],
    *[Column(f"count_{m}", "i4", (6,) if m == "joints" else ()) for m in MEASURED],
]


@dataclasses.dataclass
class Progress:
    """What a progress display shows; updated by the runtime."""

    done: int = 0
    total: int = 0
    valid: int = 0
    retried: int = 0
    faults: collections.Counter[str] = dataclasses.field(default_factory=collections.Counter)
    started_clock: float = math.nan  # clock time the first posture began (this session)


class CampaignRuntime:
    """Executes moves on a connected rig and records them; see the module docstring."""

    def __init__(
        self,
        conn: Any,
        roles: Roles,
        recorder: Recorder,
        options: RuntimeOptions,
        *,
        on_progress: Callable[[Progress], None] | None = None,
        approach: Callable[[Move, np.ndarray], Move] | None = None,
        observers: Sequence[RunObserver] = (),
        control: RunControl | None = None,
    ) -> None:
        """approach(move, sliders_now): a checked move to where `move` ends, for axes that do not
        stand at its start (`daq.recovery.approach` on the campaign's plan)."""
        self.conn, self.roles, self.rec, self.opt = conn, roles, recorder, options
        self.approach = approach
        self.observers = Observers(list(observers), record=self.event)
        self.control = control or RunControl()
        self.clock = conn.clock
        self._wall = wall_map(conn.clock)
        self.servo = conn.drivers[roles.servo]
        self.on_progress = on_progress
        self.progress = Progress()
        keep = max(options.settle.window_s, options.acquire_s) * 2 + 1.0
        self.windows = {name: ChannelWindow(keep) for name in roles.measured()}
        self._by_source = {dc: name for name, dc in roles.measured().items()}
        self.events: list[HealthEvent] = []
        self._raw = RawDrain()
        self._tasks: list[asyncio.Task[None]] = []
        self._queues: list[tuple[str, asyncio.Queue[Reading | ReadingBlock]]] = []
        self._posture = -1
        # the first `keep_rows` posture rows recorded by this runtime (an adaptive campaign's first
        # stage, for its intermediate identification; none by default: a long run stays flat)
        self.rows: list[dict[str, Any]] = []
        self.keep_rows = 0
        self._judged_until = math.inf  # clock time up to which health events were judged

    # -- plumbing -------------------------------------------------------------------------------
    async def start(self) -> None:
        for t in self.conn.transports.values():
            # deque.append is safe from a reader thread; a replay taps blocks of frames whole
            t.taps.add(self._raw.append, blocks=True)
        for dev, driver in self.conn.drivers.items():
            self._queues.append((dev, _subscribe(driver)))
            self._tasks.append(asyncio.create_task(self._events(driver.events())))
        self._tasks.append(asyncio.create_task(self._drain_raw()))
        self.event("start", "runtime", "")

    async def stop(self) -> None:
        for t in self.conn.transports.values():
            t.taps.remove(self._raw.append)
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._drain_once()

    def _take_readings(self) -> None:
        """The drivers' readings so far into the channel windows (done before the windows are
        looked at, and at every poll and setpoint, rather than by a task woken at every
        reading: the windows read the same either way, the loop turns fewer times)."""
        for dev, q in self._queues:
            while not q.empty():
                r = q.get_nowait()
                name = self._by_source.get((dev, r.channel))
                if name is None:
                    continue
                if isinstance(r, ReadingBlock):
                    self.windows[name].add_block(r)
                else:
                    self.windows[name].add(r)

    async def _events(self, q: asyncio.Queue[HealthEvent]) -> None:
        while True:
            ev = await q.get()
            self.events.append(ev)
            row = {
                "t_clock": ev.t_clock,
                "t_host": ev.t_host,
                "kind": ev.kind,
                "source": f"{ev.driver}.{ev.channel}",
                "posture": self._posture,
                "detail": _detail(ev),
            }
            self.rec.add("events", row)
            self.observers.event(row)

    def host_time(self) -> float:
        """The wall time of a record the runtime makes, through the clock's wall map (as the
        frames' stamps: on the stepped clock, the wall time the run would have had in real
        time; in a replay, the original run's)."""
        return self._wall.wall_of(self.clock.now())

    def event(self, kind: str, source: str, detail: str) -> None:
        """Record a runtime event (start, stop, fault, retry, pause, resume, guard stop...)."""
        row = {
            "t_clock": self.clock.now(),
            "t_host": self.host_time(),
            "kind": kind,
            "source": source,
            "posture": self._posture,
            "detail": detail,
        }
        self.rec.add("events", row)
        self.observers.event(row)

    def _drain_once(self, limit: int | None = None) -> bool:
        """The raw records waiting (at most about `limit`) into the recorder; True if some are
        left."""
        return self._raw.drain(self.rec, limit)

    async def _drain_raw(self) -> None:
        """Every 50 ms of clock time: the raw records to the recorder, and the drivers' readings
        into the channel windows (which prune themselves), so that neither piles up while the
        runtime looks at no window (a pause, an intermediate identification)."""
        while True:
            await asyncio.sleep(0.05)
            while self._drain_once(DRAIN_SLICE):
                await asyncio.sleep(0)  # in slices: the loop turns in between
            self._take_readings()
            await self.rec.flush_when_due()

    # -- one posture ----------------------------------------------------------------------------
    def _send(self, q: Sequence[float], move: int, kind: str, *, clear_fault: bool = False) -> None:
        """Command the axes and record the command in /trajectory (every command is recorded:
        `kind` is setpoint, hold, retreat, again or approach)."""
        q = [float(x) for x in q]
        self.servo.command(q, clear_fault=clear_fault)
        self.rec.add(
            "trajectory",
            {
                "t_clock": self.clock.now(),
                "t_host": self.host_time(),
                "move": move,
                "sliders": np.asarray(q, dtype=float),
                "kind": kind,
            },
        )

    async def _move(self, move: Move, kind: str | None = None, *, guard: bool = True) -> str | None:
        """Stream the setpoints; returns "GuardStop" if the guard stopped the motion (the axes
        are then held where they are). `guard=False`: unwatched (a retreat goes back along the
        path the axes just came, away from what stopped them)."""
        t0 = self.clock.now()
        for t_rel, q in zip(move.times, move.sliders, strict=True):
            delay = t0 + float(t_rel) - self.clock.now()
            if delay > 0:
                await self.clock.sleep(delay)
            self._take_readings()
            reason = self._guard() if guard else ""
            if reason:
                held = self._sliders_now()
                if held is not None:
                    self._send(held, move.index, "hold")
                self.event("GuardStop", "runtime", reason)
                return "GuardStop"
            self._send(q, move.index, kind or move.kind)
        return None

    def _sliders_now(self) -> np.ndarray | None:
        values = [self._latest_value(dc) for dc in self.roles.sliders]
        if any(v is None for v in values):
            return None
        return np.array(values, dtype=float)

    async def _from_here(self, move: Move) -> Move:
        """`move`, or when the axes do not stand at its start (within ON_PATH), a checked move
        from where they stand to where it ends (`approach`, given by the campaign); a move
        without a start, or a runtime without `approach`, is taken as it is. Where the axes stand
        is waited for (the encoders' first readings, at most READINGS_TIMEOUT_S)."""
        from daq.recovery import ON_PATH

        if self.approach is None or move.start_sliders is None:
            return move
        if not await self._until(lambda: self._sliders_now() is not None, READINGS_TIMEOUT_S):
            raise CommandFaultError(
                f"move {move.index + 1}: no slider readings to tell where the axes stand; "
                "stopped (data kept)"
            )
        here = self._sliders_now()
        assert here is not None
        off = float(np.max(np.abs(here - move.start_sliders)))
        if off <= ON_PATH:
            return move
        if len(move.sliders) and np.max(np.abs(here - move.sliders[-1])) <= ON_PATH:
            # already where the move ends (a resumed run's way home from home): nothing to do
            return Move(move.index, move.pose_cmd, move.times[:0], move.sliders[:0], here)
        try:
            instead = self.approach(move, here)
        except ValueError as exc:  # PlanError
            raise CommandFaultError(
                f"move {move.index + 1}: the axes stand {off * 1e3:.1f} mm from its start and no "
                f"checked move leads from there ({exc}); stopped (data kept)"
            ) from None
        self.event(
            "approach", "runtime", f"move {move.index + 1}: {off * 1e3:.1f} mm from its start"
        )
        return instead

    async def _retreat(self, move: Move) -> None:
        """After a guard stop: back along the move's own setpoints to its start (CommandFaultError
        when the axes are not on its path or do not get there)."""
        from daq.recovery import retreat

        here = self._sliders_now()
        back = None if here is None else retreat(move, here)
        if back is None:
            raise CommandFaultError(
                f"move {move.index + 1}: after the guard stop the axes are not on the planned "
                "path; stopped (data kept)"
            )
        self.event("retreat", "runtime", f"move {move.index + 1}: back along its setpoints")
        if await self._move(back, "retreat", guard=False) or not await self._until(
            self.servo.in_position, self.opt.in_position_timeout_s
        ):
            raise CommandFaultError(
                f"move {move.index + 1}: the axes did not get back along the planned path; "
                "stopped (data kept)"
            )

    def _latest_value(self, dc: tuple[str, str]) -> float | None:
        r = self.conn.drivers[dc[0]].latest(dc[1])
        return None if r is None else r.value

    def _guard(self) -> str:
        g = self.opt.guard
        lv = self.conn.drivers[self.roles.lvdt[0]].latest(self.roles.lvdt[1])
        if lv is not None and lv.valid and abs(lv.value) > g.lvdt_limit:
            return f"LVDT at {lv.value * 1e3:+.3f} mm, limit +/-{g.lvdt_limit * 1e3:.3f} mm"
        for role in (self.roles.alpha, self.roles.beta):
            r = self.conn.drivers[role[0]].latest(role[1])
            if r is not None and r.valid and abs(r.value) > g.tilt_limit:
                return (
                    f"{role[1]} at {math.degrees(r.value):+.2f} deg, "
                    f"limit +/-{math.degrees(g.tilt_limit):.2f} deg"
                )
        return ""

    async def _until(self, test: Callable[[], bool], timeout: float) -> bool:
        deadline = self.clock.now() + timeout
        while True:
            self._take_readings()
            if test():
                return True
            if self.clock.now() > deadline:
                return False
            await self.clock.sleep(self.opt.poll_s)

    async def _settle(self) -> tuple[str | None, float]:
        s = self.opt.settle
        t0 = self.clock.now()
        if s.mode == "delay":
            await self.clock.sleep(s.delay_s)
            return None, self.clock.now() - t0
        ok = await self._until(
            lambda: all_stable(self.windows, self.clock.now(), s.window_s, s.tolerances),
            s.timeout_s,
        )
        return (None if ok else "SettleTimeout"), self.clock.now() - t0

    def _span(self, ev: HealthEvent) -> tuple[float, float]:
        """The clock times a health event concerns: up to the source time of the sample that
        revealed it (else when it was detected), from the start of the silence for a Stale, from
        the period before the first lost frame for a SequenceGap."""
        end = ev.t_source if ev.t_source is not None else ev.t_clock
        if isinstance(ev, Stale):
            return min(ev.silent_since, end), end
        if isinstance(ev, SequenceGap):
            period = float(getattr(self.conn.drivers.get(ev.driver), "period", 0.0) or 0.0)
            return end - (ev.missed + 1) * period, end
        return end, end

    def _window_faults(self, t0: float, t1: float) -> list[str]:
        """Kinds of the health events that concern any time in [t0, t1] (`_span`): a fault that
        began in the window and was revealed after it (by the next frame, or the frame that
        proves a silence) counts."""
        out = []
        for ev in self.events:
            if isinstance(ev, Recovered):
                continue
            a, b = self._span(ev)
            if a <= t1 and b >= t0:
                out.append(ev.kind)
        return out

    @staticmethod
    def _frozen(stats: Mapping[str, ChannelStats]) -> list[str]:
        """Inclinometer axes whose readings did not move at all over the window: their noise
        (10 urad against a 15 urad ADC step) moves the code at rest, so a flat window is a stuck
        channel, told before the driver's StuckValue (200 samples) could fire."""
        return [
            f"Frozen:{name}"
            for name in ("alpha", "beta")
            if name in stats and stats[name].count >= 20 and stats[name].min == stats[name].max
        ]

    async def _acquire(self) -> tuple[dict[str, ChannelStats], float, float]:
        t0 = self.clock.now()
        await self.clock.sleep(self.opt.acquire_s)
        t1 = self.clock.now()
        self._take_readings()
        stats = {name: w.stats(t0, t1) for name, w in self.windows.items()}
        # events about the window can be detected after it (a Stale proven by a later frame):
        # wait the drivers' detection latency before the window is judged
        await self.clock.sleep(self.opt.judge_delay_s)
        return stats, t0, t1

    async def posture(self, move: Move) -> bool:
        """Measure one posture, with the fault policy's retries; records its row. Returns valid."""
        self._posture = move.index
        attempt = 0
        retreated = False
        while True:
            t_start = self.clock.now()
            if attempt > 0:  # what happened up to here was judged with the failed attempt
                self._judged_until = t_start
            kinds: list[str] = []
            stopped = None
            if attempt == 0 or retreated:
                retreated = False
                move = await self._from_here(move)
                stopped = await self._move(move)
            elif not self._at(move):
                # a retry after the move ended: the axes are near its end, command it again
                self._send(move.sliders[-1], move.index, "again")
            if stopped:
                kinds.append(stopped)
            elif not await self._until(self.servo.in_position, self.opt.in_position_timeout_s):
                kinds.append("InPositionTimeout")
            settle_s = math.nan
            stats: dict[str, ChannelStats] = {}
            if not kinds:
                why, settle_s = await self._settle()
                if why:
                    kinds.append(why)
                stats, _, t1 = await self._acquire()
                # windows are contiguous: what happened since the last judgment counts here
                real = self._window_faults(min(self._judged_until, t_start), t1)
                self._judged_until = t1
                kinds += real
                if not real:  # invalid or flat readings no driver event explains
                    kinds += [
                        f"Invalid:{name}"
                        for name, st in stats.items()
                        if st.invalid or st.count == 0
                    ]
                    kinds += self._frozen(stats)
            if not kinds:
                await self._record(move, stats, settle_s, attempt, "ok", valid=True)
                return True
            invented = {"Invalid": "Stale", "Frozen": "StuckValue"}
            fault_kinds = [invented.get(k.split(":")[0], k.split(":")[0]) for k in kinds]
            self.progress.faults.update(set(fault_kinds))
            action = self.opt.policy.decide(fault_kinds, attempt)
            detail = ",".join(sorted(set(kinds)))
            self.event("fault", "runtime", f"{detail}: {action}")
            if action == "abort":
                # no row: the posture was not completed, and a resumed run measures it
                raise CommandFaultError(
                    f"posture {move.index + 1}: {detail}; the fault policy aborts the campaign "
                    "(data kept: resume with daq run --resume)"
                )
            if stopped:  # held part-way: back to the move's start before anything else
                await self._retreat(move)
                retreated = True
            if action == "skip":
                await self._record(move, stats, settle_s, attempt, f"skip:{detail}", valid=False)
                return False  # (after a retreat the next move begins with an approach)
            if action == "pause":
                self.event("pause", "runtime", detail)
                healthy = await self._until(self._healthy, self.opt.policy.pause_timeout_s)
                self.event("resume", "runtime", "healthy" if healthy else "pause timed out")
                if not healthy:
                    raise CommandFaultError(
                        f"posture {move.index + 1}: {detail}; the rig did not recover within "
                        f"{self.opt.policy.pause_timeout_s:g} s (data kept)"
                    )
            attempt += 1
            self.progress.retried += 1
            self.event("retry", "runtime", f"attempt {attempt + 1}")
            if self.servo.faults():
                self._send(move.sliders[-1], move.index, "again", clear_fault=True)

    def _at(self, move: Move) -> bool:
        return (
            self.servo.in_position()
            and self.servo.targets is not None
            and np.allclose(self.servo.targets, move.sliders[-1])
        )

    def _healthy(self) -> bool:
        for dev, ch in self.roles.measured().values():
            r = self.conn.drivers[dev].latest(ch)
            if r is None or not r.valid:
                return False
        return not self.servo.faults()

    async def _record(
        self,
        move: Move,
        stats: Mapping[str, ChannelStats],
        settle_s: float,
        retries: int,
        quality: str,
        *,
        valid: bool,
    ) -> None:
        def get(name: str) -> ChannelStats:
            return stats.get(name, ChannelStats.empty())

        sl = [get(f"slider{i + 1}") for i in range(6)]
        row: dict[str, Any] = {
            "pose_cmd": move.pose_cmd,
            "joints": np.array([s.mean for s in sl]),
            "valid": bool(valid),
            "plan_index": move.index,
            "t_clock": self.clock.now(),
            "t_host": self.host_time(),
            "settle_s": settle_s,
            "retries": retries,
            "quality": quality,
            "std_joints": np.array([s.std for s in sl]),
            "count_joints": np.array([s.count for s in sl]),
        }
        for m in ("lvdt", "alpha", "beta", "phi"):
            row[m] = get(m).mean
            row[f"std_{m}"] = get(m).std
            row[f"count_{m}"] = get(m).count
        while self._drain_once(DRAIN_SLICE):
            await asyncio.sleep(0)
        await self.rec.add_posture_on_loop(row)
        if len(self.rows) < self.keep_rows:
            self.rows.append(row)
        self.progress.done += 1
        self.progress.valid += int(valid)
        if self.on_progress:
            self.on_progress(self.progress)
        self.observers.posture(row, self.progress)

    async def travel(self, move: Move, *, attempts: int = 3) -> bool:
        """A move without a measurement (home at the end, to the next posture on resume).

        An axis that does not report in position is commanded to the move's end again, up to
        `attempts` times in all; returns whether the axes arrived (if not, an `InPositionTimeout`
        event says so and the caller decides). A guard stop is a fault (CommandFaultError).
        """
        self._posture = move.index
        move = await self._from_here(move)
        stopped = await self._move(move)
        if stopped:
            raise CommandFaultError(f"move {move.index + 1}: the guard stopped it ({stopped})")
        for attempt in range(attempts):
            if await self._until(self.servo.in_position, self.opt.in_position_timeout_s):
                return True
            self.event("InPositionTimeout", "runtime", f"move {move.index + 1}, try {attempt + 1}")
            faulted = bool(self.servo.faults())
            self._send(move.sliders[-1], move.index, "again", clear_fault=faulted)
        return False

    async def _boundary(self) -> None:
        """A posture boundary: honour a remote pause or abort (`RunControl`)."""
        c = self.control
        if c.paused:
            self.event("pause", "remote", "paused by a remote command")
            await c.boundary()
            if c.abort_reason is None:
                self.event("resume", "remote", "resumed by a remote command")
        if c.abort_reason is not None:
            self.event("abort", "remote", c.abort_reason)
            raise CommandFaultError(
                f"stopped by a remote command ({c.abort_reason}); data kept: resume with "
                "daq run --resume"
            )

    async def run(self, moves: Sequence[Move], *, last: bool = True) -> Progress:
        """Measure every move in order; returns the progress. `last`: these are the campaign's
        last postures (a "stop" event says it completed)."""
        self.progress.total = max(self.progress.total, self.progress.done + len(moves))
        if math.isnan(self.progress.started_clock):
            self.progress.started_clock = self.clock.now()
        for move in moves:
            await self._boundary()
            await self.posture(move)
        if last:
            self._judge_tail()
            self.event("stop", "runtime", "completed")
        return self.progress

    def _judge_tail(self) -> None:
        """After the last posture's judgment: a health event since then (its judge delay) whose
        policy is `abort` (a servo fault) stops the run as it would have stopped the next
        posture (exit 3; every posture is kept, and a resume finishes the run)."""
        if not math.isfinite(self._judged_until):
            return
        kinds = self._window_faults(self._judged_until, self.clock.now())
        if kinds and self.opt.policy.decide(kinds, 0) == "abort":
            detail = ",".join(sorted(set(kinds)))
            self.progress.faults.update(set(kinds))
            self.event("fault", "runtime", f"{detail} after the last posture: abort")
            raise CommandFaultError(
                f"after the last posture: {detail}; the fault policy aborts the campaign "
                "(data kept: resume with daq run --resume)"
            )


def _subscribe(driver: Any) -> asyncio.Queue[Any]:
    """A driver's readings; in blocks where it hands them so (`DriverBase.subscribe` takes
    `blocks`; a driver that only matches the `Driver` protocol hands them one by one)."""
    try:
        takes_blocks = "blocks" in inspect.signature(driver.subscribe).parameters
    except (TypeError, ValueError):  # a callable without a signature to read
        takes_blocks = False
    return driver.subscribe(blocks=True) if takes_blocks else driver.subscribe()


def _detail(ev: HealthEvent) -> str:
    fields = {
        f.name: getattr(ev, f.name)
        for f in dataclasses.fields(ev)
        if f.name not in ("driver", "channel", "t_clock", "t_host", "t_source")
    }
    return " ".join(f"{k}={v}" for k, v in fields.items())
