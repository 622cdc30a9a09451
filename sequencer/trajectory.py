"""Trajectories between consecutive postures, every waypoint and setpoint checked.

A move runs along a straight line in the device's coordinates (`devicecoords`), from one posture
to the next. Waypoints sample it every `waypoint_spacing` of platform travel (and
`waypoint_spacing_deg` of orientation); their slider positions, by inverse kinematics, give the
derivative bounds of the time law (`timelaw`), which is sampled at the setpoint rate. Setpoints
are poses on the same line at the profile's path parameter, with their slider positions by
inverse kinematics: the commands a runtime sends. All moves are built at once, as flat arrays with
offsets (move k's rows are offsets[k]:offsets[k + 1]).

Every waypoint is checked against every limit (`subspace.evaluate`), every setpoint against all
but the condition number (which changes little between waypoints a few millimetres apart): a plan
with one bad setpoint is refused, naming the move.

Not modelled: how the servos follow the setpoints between two of them (a few micrometres at
100 Hz), collisions.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from calib.geometry import Geometry
from sequencer.devicecoords import from_device, to_device
from sequencer.errors import PlanError
from sequencer.limits import Limits
from sequencer.subspace import Evaluation, evaluate, slider_positions
from sequencer.timelaw import Profiles, path_parameter, profiles

MAX_POINTS = 10_000_000  # waypoints or setpoints of a plan: about 1.5 GB of arrays at the bound


def _bounded(n: int, what: str, hint: str) -> None:
    if n > MAX_POINTS:
        raise PlanError(
            "motion",
            f"the plan would need {n:,} {what} (at most {MAX_POINTS:,}): {hint}",
        )


@dataclasses.dataclass(frozen=True)
class Motion:
    """Slider speed (m/s) and acceleration (m/s^2) limits, waypoint spacing (m of platform travel
    and deg of orientation), setpoint rate (Hz)."""

    speed: float = 0.025
    accel: float = 0.25
    waypoint_spacing: float = 0.005
    waypoint_spacing_deg: float = 1.0
    rate: float = 100.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"motion.{f.name} must be a positive number, got {v!r}")


@dataclasses.dataclass(frozen=True, eq=False)
class Moves:
    """M moves: endpoints (M, 6) poses, durations (M,) s; waypoints and setpoints flattened with
    offsets (M + 1,). Waypoints include both ends of a move; setpoints exclude its start and end
    exactly on its end. `setpoint_time` counts from the start of each move."""

    start: np.ndarray
    end: np.ndarray
    duration: np.ndarray
    waypoint_offsets: np.ndarray
    waypoint_s: np.ndarray
    waypoint_poses: np.ndarray
    waypoint_sliders: np.ndarray
    setpoint_offsets: np.ndarray
    setpoint_time: np.ndarray
    setpoint_poses: np.ndarray
    setpoint_sliders: np.ndarray
    profiles: Profiles
    waypoint_check: Evaluation
    setpoint_check: Evaluation

    def __len__(self) -> int:
        return len(self.duration)

    @property
    def n_waypoints(self) -> int:
        return len(self.waypoint_s)

    @property
    def n_setpoints(self) -> int:
        return len(self.setpoint_time)

    def move_of_setpoint(self) -> np.ndarray:
        """The move (M,) index of every setpoint."""
        return np.repeat(np.arange(len(self)), np.diff(self.setpoint_offsets))

    def slider_travel(self, start_sliders: np.ndarray) -> np.ndarray:
        """Total travel (6,) of each slider over all setpoints, from `start_sliders` (6,)."""
        path = np.vstack([np.asarray(start_sliders)[None], self.setpoint_sliders])
        return np.sum(np.abs(np.diff(path, axis=0)), axis=0)

    def setpoint_speeds(self, start_sliders: np.ndarray, rate: float) -> np.ndarray:
        """Largest slider speed (S,) between each setpoint and the one before, m/s."""
        path = np.vstack([np.asarray(start_sliders)[None], self.setpoint_sliders])
        return np.max(np.abs(np.diff(path, axis=0)), axis=1) * rate


def _segments(qa: np.ndarray, qb: np.ndarray, pa: np.ndarray, pb: np.ndarray, m: Motion):
    chord = np.linalg.norm(pb[:, :3] - pa[:, :3], axis=1) / m.waypoint_spacing
    turn = np.max(np.abs(qb[:, 3:] - qa[:, 3:]), axis=1) / math.radians(m.waypoint_spacing_deg)
    return np.maximum(np.ceil(np.maximum(chord, turn)), 2).astype(int)


def _derivative_bounds(
    s: np.ndarray, lam: np.ndarray, move: np.ndarray, n_moves: int
) -> tuple[np.ndarray, np.ndarray]:
    """max |dlambda/ds| and max |d2lambda/ds2| (M,) of each move, from its waypoints (W,) with
    path parameters s, slider positions lam (W, 6) and move indices `move`."""
    ds = np.diff(s)
    inner = move[1:] == move[:-1]  # pairs of waypoints of the same move
    fd = np.diff(lam, axis=0) / np.where(inner, ds, 1.0)[:, None]
    v = np.zeros(n_moves)
    np.maximum.at(v, move[:-1][inner], np.max(np.abs(fd[inner]), axis=1))
    both = inner[1:] & inner[:-1]
    h = 0.5 * (ds[1:] + ds[:-1])
    sd = (fd[1:] - fd[:-1]) / np.where(both, h, 1.0)[:, None]
    a = np.zeros(n_moves)
    np.maximum.at(a, move[:-2][both], np.max(np.abs(sd[both]), axis=1))
    return v, a


def _setpoints(
    g: Geometry,
    limits: Limits,
    motion: Motion,
    prof: Profiles,
    q: tuple[np.ndarray, np.ndarray, np.ndarray],
    which: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Setpoint moves, times, poses and slider positions of the moves `which` (sorted)."""
    qa, qb, pb = q
    nset = np.round(prof.rounded[which] * motion.rate).astype(int)
    off = np.concatenate([[0], np.cumsum(nset)])
    local = np.repeat(np.arange(len(which)), nset)
    smove = which[local]
    tick = np.arange(off[-1]) - off[local] + 1
    st = tick / motion.rate
    ss = path_parameter(st, smove, prof)
    last = off[1:] - 1
    ss[last] = 1.0
    sq = qa[smove] + ss[:, None] * (qb - qa)[smove]
    sposes = from_device(g, limits, sq)
    sposes[last] = pb[which]
    return smove, st, sposes, slider_positions(g, sposes)


def _peaks(
    lam: np.ndarray, move: np.ndarray, n_moves: int, starts: np.ndarray, rate: float
) -> tuple[np.ndarray, np.ndarray]:
    """Largest slider speed and acceleration (M,) of each move's setpoints (from rest at the
    move's start `starts` (M, 6), to rest at its last setpoint)."""
    first = np.r_[True, move[1:] != move[:-1]]
    prev = np.where(first[:, None], starts[move], np.roll(lam, 1, axis=0))
    vel = (lam - prev) * rate  # velocity over the tick ending at each setpoint
    v = np.zeros(n_moves)
    np.maximum.at(v, move, np.max(np.abs(vel), axis=1))
    prev_vel = np.where(first[:, None], 0.0, np.roll(vel, 1, axis=0))
    acc = np.abs(vel - prev_vel) * rate
    last = np.r_[move[1:] != move[:-1], True]
    acc_end = np.where(last[:, None], np.abs(vel) * rate, 0.0)  # stopping after the last one
    a = np.zeros(n_moves)
    np.maximum.at(a, move, np.max(np.maximum(acc, acc_end), axis=1))
    return v, a


def _fail(check: Evaluation, rows_move: np.ndarray, times: np.ndarray | None, what: str) -> None:
    bad = np.flatnonzero(~check.ok)
    if len(bad) == 0:
        return
    i = int(bad[0])
    k = int(rows_move[i])
    when = f" at {times[i]:.2f} s" if times is not None else ""
    raise PlanError(
        "motion",
        f"move {k + 1} ({_name(k)}){when} leaves the subspace at a {what}: {check.why(i)}; "
        f"{len(np.unique(rows_move[bad]))} move(s) refused",
    )


def _name(k: int) -> str:
    return f"to posture {k + 1}" if k == 0 else f"posture {k} to {k + 1}"


def plan_moves(
    g: Geometry, limits: Limits, motion: Motion, path: np.ndarray, *, check: bool = True
) -> Moves:
    """The moves along `path` (K, 6), poses in visiting order (home first, home again last when
    the campaign returns there). Raises PlanError naming the first move that leaves the subspace.
    """
    path = np.atleast_2d(np.asarray(path, dtype=float))
    q = to_device(g, limits, path)
    qa, qb, pa, pb = q[:-1], q[1:], path[:-1], path[1:]
    n_moves = len(qa)
    nseg = _segments(qa, qb, pa, pb, motion)
    _bounded(int(np.sum(nseg + 1)), "waypoints", "widen motion.waypoint_spacing(_deg)")
    wp_off = np.concatenate([[0], np.cumsum(nseg + 1)])
    wmove = np.repeat(np.arange(n_moves), nseg + 1)
    local = np.arange(wp_off[-1]) - wp_off[wmove]
    ws = local / nseg[wmove]
    wq = qa[wmove] + ws[:, None] * (qb - qa)[wmove]
    wposes = from_device(g, limits, wq)
    wposes[wp_off[:-1]] = pa  # the ends exactly
    wposes[wp_off[1:] - 1] = pb
    wlam = slider_positions(g, wposes)
    d1, d2 = _derivative_bounds(ws, wlam, wmove, n_moves)
    starts = wlam[wp_off[:-1]]
    prof = profiles(d1, d2, motion.speed, motion.accel, motion.rate)
    _bounded(
        int(np.sum(np.round(prof.rounded * motion.rate))),
        "setpoints",
        "raise motion.slider_speed or lower motion.setpoint_rate or postures.count",
    )
    smove, st, sposes, slam = _setpoints(g, limits, motion, prof, (qa, qb, pb), np.arange(n_moves))
    for _ in range(6):
        # the waypoints' differences can miss a peak between them: measure the peaks on the
        # setpoints, and slow down (only) the moves that exceed a limit
        v_peak, a_peak = _peaks(slam, smove, n_moves, starts, motion.rate)
        over_v = np.maximum(v_peak / motion.speed, 1.0)
        over_a = np.maximum(a_peak / motion.accel, 1.0)
        bad = np.flatnonzero((over_v > 1.0 + 1e-9) | (over_a > 1.0 + 1e-9))
        if len(bad) == 0:
            break
        # speed falls as 1/d1 when cruising and as 1/sqrt(d1) when accelerating throughout
        d1[bad] *= over_v[bad] ** 2 * over_a[bad] * 1.001
        d2[bad] *= over_a[bad] * 1.001
        prof = profiles(d1, d2, motion.speed, motion.accel, motion.rate)
        keep = ~np.isin(smove, bad)
        new = _setpoints(g, limits, motion, prof, (qa, qb, pb), bad)
        merged = [
            np.concatenate([old[keep], fresh])
            for old, fresh in zip((smove, st, sposes, slam), new, strict=True)
        ]
        order = np.argsort(merged[0], kind="stable")
        smove, st, sposes, slam = (arr[order] for arr in merged)
    sp_off = np.concatenate([[0], np.cumsum(np.bincount(smove, minlength=n_moves))])
    wcheck = evaluate(g, limits, wposes, wlam)
    scheck = evaluate(g, limits, sposes, slam, condition=False)
    if check:
        _fail(wcheck, wmove, None, "waypoint")
        _fail(scheck, smove, st, "setpoint")
    return Moves(
        start=pa,
        end=pb,
        duration=prof.rounded,
        waypoint_offsets=wp_off,
        waypoint_s=ws,
        waypoint_poses=wposes,
        waypoint_sliders=wlam,
        setpoint_offsets=sp_off,
        setpoint_time=st,
        setpoint_poses=sposes,
        setpoint_sliders=slam,
        profiles=prof,
        waypoint_check=wcheck,
        setpoint_check=scheck,
    )


def cartesian_leaves(
    g: Geometry, limits: Limits, path: np.ndarray, samples: int = 21
) -> np.ndarray:
    """Which moves (M,) of `path` (K, 6) would leave the subspace along a straight line in
    Cartesian space (position and Euler angles linear), sampled at `samples` points: what the
    interpolation in device coordinates avoids."""
    path = np.atleast_2d(np.asarray(path, dtype=float))
    s = np.linspace(0.0, 1.0, samples)
    a, b = path[:-1], path[1:]
    pts = a[:, None, :] + s[None, :, None] * (b - a)[:, None, :]
    ok = evaluate(g, limits, pts.reshape(-1, 6), condition=False).ok.reshape(len(a), samples)
    return ~np.all(ok, axis=1)
