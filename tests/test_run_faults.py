"""`daq run` under faults scheduled in the rig file, on the stepped clock (`sim.speed = "max"`).

The stepped clock makes a run reproducible: a run whose rig file schedules a fault is the same as
the run without it up to the moment the fault begins. So a baseline run tells when each
posture's acquisition window is, and a fault is scheduled inside the window of a chosen posture
(rig time equals the clock time of the run: both start at 0 when recording starts, which
`_sessions` checks). The run's own file then says what happened: the drivers' health events and
the runtime's `fault`, `retry`, `pause` events in `/events`, one row per posture in `/postures`.

Every run here is a copy of the quick campaign (boards at 250 Hz, acquisition 0.2 s) with few
postures and no identification, run through `daq.cli.main` in this process.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
import tomli_w

from daq.runtime import RuntimeOptions
from drivers.conversions import format_panel_line
from drivers.dbc import load_database
from tests.conftest import EXAMPLE, ROOT
from tests.test_hostile_kit import Outcome, run_in_process

pytestmark = pytest.mark.slow

QUICK_CAMPAIGN = ROOT / "examples" / "quick-campaign.toml"
QUICK_RIG = ROOT / "examples" / "quick-rig.toml"
# the runtime waits this long after an acquisition window before judging it and recording the row
JUDGE_S = RuntimeOptions.__dataclass_fields__["judge_delay_s"].default
DRIVER_KINDS = {
    "Stale",
    "SequenceGap",
    "DuplicateFrame",
    "StuckValue",
    "NoiseBurst",
    "ParseError",
    "DeviceFault",
    "TransportDown",
}
RUN_LIMIT_S = 120.0


# -- writing and running a campaign ----------------------------------------------------------------


def write_campaign(
    d: Path,
    *,
    count: int,
    faults: list[dict[str, Any]] = (),  # type: ignore[assignment]
    policy: dict[str, Any] | None = None,
) -> Path:
    """The quick campaign in `d` on the stepped clock, with `count` postures, no identification,
    no return home at the end, `faults` in its rig file's [[sim.faults]] and `policy` in its
    [faults]; returns its path."""
    d.mkdir(parents=True, exist_ok=True)
    rig = tomllib.loads(QUICK_RIG.read_text())
    rig["geometry"] = str(EXAMPLE)
    rig["sim"]["speed"] = "max"
    rig["sim"]["faults"] = [dict(f) for f in faults]
    (d / "rig.toml").write_text(tomli_w.dumps(rig))
    camp = tomllib.loads(QUICK_CAMPAIGN.read_text())
    camp["rig"] = "rig.toml"
    camp["campaign"]["output"] = "run.h5"
    camp["postures"]["count"] = count
    camp.setdefault("identify", {})["enabled"] = False
    camp.setdefault("faults", {}).update(policy or {})
    camp.setdefault("motion", {})["return_home"] = False
    path = d / "campaign.toml"
    path.write_text(tomli_w.dumps(camp))
    return path


def acquire_s(campaign: Path) -> float:
    return float(tomllib.loads(campaign.read_text())["acquire"]["duration"])


def daq_run(d: Path, *args: str) -> Outcome:
    """`daq -q run ARGS` in this process, in directory `d`."""
    return run_in_process(["-q", "run", *args], d, limit=RUN_LIMIT_S)


# -- reading a run file ----------------------------------------------------------------------------


@dataclasses.dataclass
class Events:
    t_clock: np.ndarray
    t_host: np.ndarray
    kind: list[str]
    source: list[str]
    posture: np.ndarray
    detail: list[str]

    def rows(self, *, kind: str | None = None, posture: int | None = None) -> list[int]:
        return [
            i
            for i in range(len(self.kind))
            if (kind is None or self.kind[i] == kind)
            and (posture is None or self.posture[i] == posture)
        ]


@dataclasses.dataclass
class Run:
    path: Path
    attrs: dict[str, Any]
    postures: dict[str, np.ndarray]
    events: Events
    acquire_s: float

    def window(self, t_record: float) -> tuple[float, float]:
        """The acquisition window of an attempt judged (recorded, or its `fault` event) at
        `t_record`: it ends `JUDGE_S` before, and lasts the campaign's acquisition."""
        return t_record - JUDGE_S - self.acquire_s, t_record - JUDGE_S

    def attempts(self, index: int) -> list[tuple[str, tuple[float, float]]]:
        """Each attempt at plan posture `index` that acquired: the runtime's verdict (the `fault`
        event's detail, or "recorded") and its acquisition window, in order."""
        ev = self.events
        out = [
            (ev.detail[i], self.window(float(ev.t_clock[i])))
            for i in ev.rows(kind="fault", posture=index)
        ]
        rows = np.flatnonzero(self.postures["plan_index"] == index)
        for r in rows:
            out.append(("recorded", self.window(float(self.postures["t_clock"][r]))))
        return out


def _text(a: np.ndarray) -> list[str]:
    return [x.decode("utf-8") for x in a]


def read(path: Path, campaign: Path) -> Run:
    with h5py.File(path, "r", swmr=True, libver=("v110", "v114")) as f:
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        postures = {k: f["postures"][k][()] for k in f["postures"]}
        e = f["events"]
        events = Events(
            e["t_clock"][()],
            e["t_host"][()],
            _text(e["kind"][()]),
            _text(e["source"][()]),
            e["posture"][()],
            _text(e["detail"][()]),
        )
    postures["quality"] = np.array(_text(postures["quality"]))
    return Run(path, attrs, postures, events, acquire_s(campaign))


def _sessions(run: Run) -> list[tuple[int, int]]:
    """The event rows of each session of the run (a new one at each `start`: the first run and
    each resume), as [first, end) ranges. Each session's clock and its rig's time start at 0
    when it starts (checked), so a rig-file fault's start is a clock time of every session."""
    starts = run.events.rows(kind="start")
    assert starts and starts[0] == 0
    for i in starts:
        assert run.events.t_clock[i] == 0.0, "a session's clock did not start at 0"
    counts = json.loads(run.attrs["sim_counts"])
    assert counts["start"]["t_rig"] == 0.0, "the rig's time did not start with the recording"
    return list(zip(starts, [*starts[1:], len(run.events.kind)], strict=True))


def health_events(run: Run) -> list[tuple[int, float, str, str]]:
    """(session, t_clock, kind, source) of every driver health event except Recovered."""
    out = []
    for s, (a, b) in enumerate(_sessions(run)):
        for i in range(a, b):
            if run.events.kind[i] in DRIVER_KINDS:
                out.append(
                    (s, float(run.events.t_clock[i]), run.events.kind[i], run.events.source[i])
                )
    return out


def posture_sessions(run: Run) -> np.ndarray:
    """The session of each posture row, by its host time against the sessions' start events."""
    starts = np.array([run.events.t_host[a] for a, _ in _sessions(run)])
    return np.searchsorted(starts, run.postures["t_host"], side="right") - 1


def assert_no_fault_in_valid_windows(run: Run, faults: list[dict[str, Any]]) -> None:
    """No posture recorded as valid has, inside its acquisition window, a driver health event or
    the active span of a scheduled fault (in the clock of the session that recorded it)."""
    events = health_events(run)
    sessions = posture_sessions(run)
    for r in np.flatnonzero(run.postures["valid"]):
        a0, a1 = run.window(float(run.postures["t_clock"][r]))
        index = int(run.postures["plan_index"][r])
        inside = [e for e in events if e[0] == sessions[r] and a0 <= e[1] <= a1]
        assert not inside, f"valid posture {index + 1}, window [{a0:.3f}, {a1:.3f}]: {inside}"
        for f in faults:
            start, end = f["start"], f["start"] + f["duration"]
            assert end <= a0 or start >= a1, (
                f"valid posture {index + 1}, window [{a0:.3f}, {a1:.3f}] s, "
                f"overlaps the {f['kind']} fault on {f['target']} over [{start:.3f}, {end:.3f}] s"
            )


# -- the baseline runs and the faulted runs ------------------------------------------------------

N = 2  # postures of the per-kind runs: the fault hits the first, the second shows the run goes on


@dataclasses.dataclass(frozen=True)
class Case:
    """A fault scheduled `at` seconds after the start of posture 1's acquisition window."""

    id: str
    kind: str
    target: str
    at: float
    duration: float
    channel: int | None = None
    magnitude: float = 0.0
    probability: float = 1.0
    policy: tuple[tuple[str, Any], ...] = ()
    sees: tuple[str, ...] = ()  # the driver health events it must cause
    verdicts: tuple[str, ...] = ()  # the runtime's verdict on each faulty attempt, in order
    valid: bool = True  # how posture 1 is recorded in the end

    def fault(self, a0: float) -> dict[str, Any]:
        f: dict[str, Any] = {
            "kind": self.kind,
            "target": self.target,
            "start": round(a0 + self.at, 6),
            "duration": self.duration,
        }
        if self.channel is not None:
            f["channel"] = self.channel
        if self.magnitude:
            f["magnitude"] = self.magnitude
        if self.probability < 1.0:
            f["probability"] = self.probability
        return f


# one per fault kind of the simulator (two targets for `disconnect`), with the action the
# campaign's [faults] gives them here
CASES = [
    # half the encoder frames lost over both attempts: retried once, then skipped
    Case(
        "drop",
        "drop",
        "encoder",
        0.051,
        0.45,
        probability=0.5,
        policy=(("sequence_gap", {"action": "retry", "retries": 1, "then": "skip"}),),
        sees=("SequenceGap",),
        verdicts=("retry", "skip"),
        valid=False,
    ),
    Case(
        "duplicate",
        "duplicate",
        "rotary",
        0.051,
        0.021,
        policy=(("duplicate_frame", "skip"),),
        sees=("DuplicateFrame",),
        verdicts=("skip",),
        valid=False,
    ),
    # stuck since the move, so that the driver's 200 samples (0.8 s at 250 Hz) end inside the
    # window; released inside it too
    Case(
        "stuck",
        "stuck",
        "adc",
        -0.649,
        0.8,
        channel=0,
        sees=("StuckValue",),
        verdicts=("retry",),
    ),
    Case(
        "noise",
        "noise",
        "adc",
        0.051,
        0.1,
        channel=1,
        magnitude=0.01,
        sees=("NoiseBurst",),
        verdicts=("retry",),
    ),
    Case("garble", "garble", "meter", 0.051, 0.1, sees=("ParseError",), verdicts=("retry",)),
    Case(
        "partial",
        "partial",
        "meter",
        0.051,
        0.1,
        policy=(("parse_error", "skip"),),
        sees=("ParseError",),
        verdicts=("skip",),
        valid=False,
    ),
    Case(
        "disconnect-meter",
        "disconnect",
        "meter",
        0.051,
        0.1,
        sees=("TransportDown",),
        verdicts=("pause",),
    ),
    Case(
        "disconnect-rotary",
        "disconnect",
        "rotary",
        0.021,
        0.1,
        sees=("Stale", "SequenceGap"),
        verdicts=("retry",),
    ),
    Case(
        "silence",
        "silence",
        "bus",
        0.021,
        0.1,
        policy=(("stale", "skip"), ("sequence_gap", "skip")),
        sees=("Stale",),
        verdicts=("skip",),
        valid=False,
    ),
    # the LVDT driven past its stroke: a DeviceFault, retried here (a servo's aborts, below)
    Case(
        "offset",
        "offset",
        "meter",
        0.051,
        0.1,
        magnitude=0.02,
        policy=(("device_fault", {"action": "retry", "retries": 2, "then": "skip"}),),
        sees=("DeviceFault",),
        verdicts=("retry",),
    ),
]
CASE_IDS = [c.id for c in CASES]


@dataclasses.dataclass
class Done:
    campaign: Path
    run: Path
    outcome: Outcome
    faults: list[dict[str, Any]]

    def read(self) -> Run:
        return read(self.run, self.campaign)


class Runs:
    """The runs of this module, each made once: baselines by posture count, faulted runs by key.

    On the stepped clock a run repeats exactly as long as the host serves the meter's pty in
    time: before time jumps, the loop waits at most `drivers.stepped.EXPECT_IO_WAIT` of real
    time for a line the meter wrote. A host too busy for that can shift a run's times (seen on a
    host loaded by other work: a Stale panel meter, a posture settling 80 ms later), and a fault
    aimed from the baseline can then miss its window; so a faulted run is checked to have
    reached its posture as the baseline did (its first attempt there acquiring over the
    baseline's window), and when it has not, both are made again, at most twice.
    """

    def __init__(self, root: Path) -> None:
        self.root = root
        self.done: dict[str, Done] = {}
        self.remade = 0

    def _run(self, d: Path, count: int, faults: list[dict[str, Any]], **kw: Any) -> Done:
        camp = write_campaign(d, count=count, faults=faults, **kw)
        return Done(camp, d / "run.h5", daq_run(d, str(camp)), faults)

    def baseline(self, count: int) -> Run:
        key = f"baseline-{count}"
        if key not in self.done:
            self.done[key] = self._run(self.root / f"{key}-{self.remade}", count, [])
        done = self.done[key]
        assert done.outcome.status == 0, done.outcome.err
        return done.read()

    def aimed(
        self,
        key: str,
        count: int,
        index: int,
        faults_at: Callable[[float, float], list[dict[str, Any]]],
        policy: dict[str, Any] | None = None,
    ) -> Done:
        """A run of `count` postures with the faults `faults_at(a0, a1)` places from the
        baseline's acquisition window [a0, a1] of plan posture `index` (0 first)."""
        if key in self.done:
            return self.done[key]
        for attempt in range(3):
            base = self.baseline(count)
            t = float(base.postures["t_clock"][base.postures["plan_index"] == index][0])
            a0, a1 = base.window(t)
            clean = not any(base.events.rows(kind="fault", posture=i) for i in range(index + 1))
            done = self._run(
                self.root / f"{key}-{attempt}", count, faults_at(a0, a1), policy=policy
            )
            attempts = done.read().attempts(index)
            if clean and attempts and attempts[0][1] == pytest.approx((a0, a1), abs=1e-9):
                break
            del self.done[f"baseline-{count}"]
            self.remade += 1
        self.done[key] = done
        return done

    def case(self, case: Case) -> Done:
        return self.aimed(case.id, N, 0, lambda a0, a1: [case.fault(a0)], policy=dict(case.policy))


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Runs:
    return Runs(tmp_path_factory.mktemp("runs"))


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_a_fault_in_an_acquisition_window_is_handled_as_the_campaign_says(
    case: Case, runs: Runs
) -> None:
    done = runs.case(case)
    base = runs.baseline(N)
    assert done.outcome.status == 0, done.outcome.err
    run = done.read()
    fault = done.faults[0]
    start, end = fault["start"], fault["start"] + fault["duration"]
    attempts = run.attempts(0)
    # the first attempt is the baseline's, and the fault was active inside its window
    _, (a0, a1) = attempts[0]
    b0, b1 = base.window(float(base.postures["t_clock"][0]))
    assert (a0, a1) == pytest.approx((b0, b1), abs=1e-9)
    assert start < a1 and end > a0
    # the runtime's verdict on each attempt, then the posture as recorded
    assert [v.rsplit(": ", 1)[-1] for v, _ in attempts[:-1]] == list(case.verdicts)
    assert attempts[-1][0] == "recorded"
    row = int(np.flatnonzero(run.postures["plan_index"] == 0)[0])
    assert bool(run.postures["valid"][row]) is case.valid
    if case.valid:
        assert run.postures["quality"][row] == "ok"
        assert run.postures["retries"][row] == len(case.verdicts)
    else:
        assert run.postures["quality"][row].startswith("skip:")
        assert run.postures["retries"][row] == len(case.verdicts) - 1
        assert run.postures["quality"][row] == "skip:" + attempts[-2][0].rsplit(": ", 1)[0]
    # the drivers told what the fault did, after it began and by the end of the last attempt
    seen = {k for _, t, k, _ in health_events(run) if start <= t <= attempts[-1][1][1] + JUDGE_S}
    assert set(case.sees) <= seen, seen
    if "pause" in case.verdicts:
        assert run.events.rows(kind="pause", posture=0) and run.events.rows(
            kind="resume", posture=0
        )
    # the run went on to the end, every posture once in plan order
    assert run.postures["plan_index"].tolist() == list(range(N))
    assert run.attrs["state"] == "complete"
    assert_no_fault_in_valid_windows(run, done.faults)


# -- a servo fault aborts; the run is resumed ---------------------------------------------------

# three postures: the resumed run (to posture 2 directly, then posture 3) ends before the rig time
# at which the fault recurs in it
ABORT_N = 3


def test_a_servo_fault_aborts_with_status_3_and_the_run_resumes(runs: Runs) -> None:
    def servo(a0: float, a1: float) -> list[dict[str, Any]]:
        return [
            {"kind": "servo", "target": "servo", "channel": 2, "start": round(a0 + 0.051, 6)}
            | {"duration": 0.02}
        ]

    done = runs.aimed("servo", ABORT_N, ABORT_N - 1, servo)
    base = runs.baseline(ABORT_N)
    a0, a1 = base.window(float(base.postures["t_clock"][ABORT_N - 1]))
    [fault] = done.faults
    err = done.outcome.err.strip().splitlines()
    assert done.outcome.status == 3, done.outcome.err
    assert len(err) == 1 and err[0].startswith(f"daq: error: posture {ABORT_N}: DeviceFault")
    assert "--resume" in err[0]
    run = done.read()
    # the postures before the fault are in the file, valid; the aborted one is not
    assert run.postures["plan_index"].tolist() == list(range(ABORT_N - 1))
    assert run.postures["valid"].all()
    assert run.attrs["state"] == "stopped"
    [(verdict, (w0, w1))] = run.attempts(ABORT_N - 1)
    assert verdict == "DeviceFault: abort"
    assert (w0, w1) == pytest.approx((a0, a1), abs=1e-9)
    assert [k for _, t, k, s in health_events(run) if s == "servo.axis3"] == ["DeviceFault"]
    before = run.postures
    # resumed from the file alone: the remaining posture measured, nothing acquired lost
    again = daq_run(done.run.parent, "--resume", str(done.run))
    assert again.status == 0, again.err
    after = read(done.run, done.campaign)
    assert after.postures["plan_index"].tolist() == list(range(ABORT_N))
    assert after.attrs["state"] == "complete"
    assert len(after.events.rows(kind="start")) == 2
    for name in ("joints", "lvdt", "alpha", "beta", "phi", "valid", "t_clock"):
        assert np.array_equal(after.postures[name][: ABORT_N - 1], before[name])
    assert_no_fault_in_valid_windows(after, [fault])


# -- every frame and byte the simulator sent is in the file -------------------------------------


def _keys() -> dict[int, str]:
    """Frame id -> the simulator's sequence key of that stream (enc0.., rot, adc, servo0..)."""
    db = load_database()
    keys = {db.get_message_by_name(f"ENC_CH{i + 1}").frame_id: f"enc{i}" for i in range(6)}
    keys[db.get_message_by_name("ROT_CH1").frame_id] = "rot"
    keys[db.get_message_by_name("ADC_FRAME").frame_id] = "adc"
    for i in range(6):
        keys[db.get_message_by_name(f"SERVO_STATUS{i + 1}").frame_id] = f"servo{i}"
    return keys


def sequence_steps(ids: np.ndarray, dlc: np.ndarray, data: np.ndarray) -> dict[int, np.ndarray]:
    """Per frame id, the steps (mod 256) between consecutive frames' SEQ signals, read where the
    DBC puts them (checked against cantools' decoding of each stream's first frame); every
    frame has its message's length."""
    db = load_database()
    out = {}
    for fid in np.unique(ids):
        msg = db.get_message_by_frame_id(int(fid))
        sig = msg.get_signal_by_name("SEQ")
        assert sig.byte_order == "little_endian" and sig.start % 8 == 0 and sig.length == 8
        rows = data[ids == fid]
        assert (dlc[ids == fid] == msg.length).all()
        seq = rows[:, sig.start // 8].astype(int)
        assert msg.decode(bytes(rows[0][: msg.length]), decode_choices=False)["SEQ"] == seq[0]
        out[int(fid)] = np.diff(seq) % 256
    return out


COUNTED = ["baseline", "drop", "duplicate", "silence", "disconnect-meter", "partial"]


@pytest.mark.parametrize("key", COUNTED)
def test_every_frame_and_byte_the_simulator_sent_is_recorded(key: str, runs: Runs) -> None:
    if key == "baseline":
        runs.baseline(N)
        done = runs.done[f"baseline-{N}"]
    else:
        done = runs.case(next(c for c in CASES if c.id == key))
    run = done.read()
    counts = json.loads(run.attrs["sim_counts"])
    start, end = counts["start"], counts["end"]
    effects = {k: n - start["faults"].get(k, 0) for k, n in end["faults"].items()}
    with h5py.File(done.run, "r") as f:
        can = {k: f["raw/can/can"][k][()] for k in ("id", "flags", "dlc", "data")}
        t_serial = f["raw/serial/lvdt/t_clock"][()]
        length = f["raw/serial/lvdt/length"][()].astype(int)
    tx = (can["flags"] & 2) != 0
    # every frame the simulator sent while recording is a received row, every command it took
    # a sent row: exactly, none in flight at either end (the stepped clock does not move while
    # recording starts or stops)
    assert int((~tx).sum()) == end["frames_sent"] - start["frames_sent"]
    assert int(tx.sum()) == end["commands_received"] - start["commands_received"]
    # per stream, the sequence numbers step by one, except where the simulator says a fault
    # used one up without sending the frame (dropped, silent) or sent a frame twice
    keys = _keys()
    received = sequence_steps(can["id"][~tx], can["dlc"][~tx], can["data"][~tx])
    assert set(received) == set(keys)  # every stream of the rig
    for fid, steps in received.items():
        k = keys[fid]
        lost = effects.get(f"dropped:{k}", 0) + effects.get(f"silent:{k}", 0)
        assert int(np.sum(steps[steps > 1] - 1)) == lost, (k, lost)
        assert int(np.sum(steps == 0)) == effects.get(f"duplicated:{k}", 0), k
    sent = sequence_steps(can["id"][tx], can["dlc"][tx], can["data"][tx])
    assert len(sent) == 6  # the six axes' commands
    for fid, steps in sent.items():
        assert (steps == 1).all(), f"commands of frame {fid:#x} lost or repeated"
    # every byte the meter wrote reached the file, except lines written while its port was
    # closed on the host's side: after a disconnect, from the moment the pty is back until the
    # driver has opened it again (a serial line keeps nothing for a reader that is not there)
    line = len(format_panel_line(0.0))
    gone = [f for f in done.faults if f["kind"] == "disconnect" and f["target"] == "meter"]
    if not gone:
        assert int(length.sum()) == end["meter_bytes"] - start["meter_bytes"]
        return
    [f] = gone
    back = f["start"] + f["duration"]
    lines = sum(n for k, n in effects.items() if k.startswith("meter:"))
    before = int(length[t_serial < f["start"]].sum())
    assert before == line * (lines - end["meter_bytes"] // line)  # all of the first pty's
    first = float(t_serial[t_serial > back][0])
    meter_hz = tomllib.loads((done.campaign.parent / "rig.toml").read_text())["sim"]["rates"]
    period = 1.0 / meter_hz["meter_hz"]
    unread = math.floor(first / period + 1e-6) - math.ceil(back / period - 1e-6)
    assert 0 < unread * period <= 0.5  # the driver reopens within its retry pauses
    assert int(length.sum()) == before + end["meter_bytes"] - line * unread


# -- faults at the edges of a window (each once let through by the runtime) ----------------------
# a stuck inclinometer axis over the whole window (the flat-window check compared the deviation
# with 0.0, which rounding misses); a gap or a silence that begins in the window and is revealed
# after it (judged by the span of time it concerns, not the instant of the revealing sample); a
# servo fault during the judge delay after a window (windows are contiguous, and the last
# posture's delay is judged at the end); a noise burst whose invalid readings were also counted
# as a Stale, whose retry outranked the campaign's skip


@pytest.mark.parametrize(
    "case",
    [
        pytest.param(
            Case("stuck-whole-window", "stuck", "adc", -0.002, 0.205, channel=0),
            id="stuck-whole-window",
        ),
        pytest.param(
            Case("gap-at-window-end", "drop", "encoder", 0.181, 0.03),
            id="gap-at-window-end",
        ),
        pytest.param(
            Case("silence-at-window-end", "disconnect", "rotary", 0.161, 0.1),
            id="silence-at-window-end",
        ),
    ],
)
def test_no_fault_in_an_acquisition_window_slips_into_a_valid_posture(
    case: Case, runs: Runs
) -> None:
    done = runs.case(case)
    assert done.outcome.status == 0, done.outcome.err
    run = done.read()
    f = done.faults[0]
    _, (a0, a1) = run.attempts(0)[0]
    assert f["start"] < a1 and f["start"] + f["duration"] > a0  # the fault is in the window
    assert_no_fault_in_valid_windows(run, done.faults)


def test_a_servo_fault_just_after_a_window_aborts(runs: Runs) -> None:
    def servo(a0: float, a1: float) -> list[dict[str, Any]]:
        return [
            {"kind": "servo", "target": "servo", "channel": 2, "start": round(a1 + 0.051, 6)}
            | {"duration": 0.02}
        ]

    done = runs.aimed("servo-after-window", N, N - 1, servo)
    run = done.read()
    assert "DeviceFault" in {k for _, _, k, _ in health_events(run)}
    assert done.outcome.status == 3, done.outcome.err


def test_a_noise_burst_is_skipped_when_the_campaign_says_skip(runs: Runs) -> None:
    noise = next(c for c in CASES if c.id == "noise")
    case = dataclasses.replace(noise, id="noise-skip", policy=(("noise_burst", "skip"),))
    done = runs.case(case)
    run = done.read()
    [(verdict, _), *_] = run.attempts(0)
    assert verdict == "NoiseBurst: skip"  # the burst's invalid readings are not a second fault
