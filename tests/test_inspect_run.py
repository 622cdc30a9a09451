"""`daq inspect` on run files of `daq run`: one that another process is writing, the same after
that process was killed with SIGKILL, a finished run with faults, one a fault stopped; a
synthetic run with a calibration saved in it; a truncated run file of `daq run`.

The runs are copies of the quick campaign on the stepped clock (`tests.test_run_faults`); the
figures `daq inspect` prints are compared with what the file holds, read here with h5py."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from tests.conftest import EXAMPLE
from tests.test_hostile_kit import Outcome, run_in_process
from tests.test_run import wait_for_postures
from tests.test_run_faults import DRIVER_KINDS, daq_run, write_campaign

pytestmark = pytest.mark.slow


def inspect(path: Path) -> Outcome:
    return run_in_process(["inspect", str(path)], path.parent, limit=60.0)


def tables(path: Path) -> dict[str, Any]:
    """The posture and event columns `daq inspect` counts, and the root attributes."""
    with h5py.File(path, "r", swmr=True, libver=("v110", "v114")) as f:
        out: dict[str, Any] = {
            f"postures/{k}": f["postures"][k][()] for k in ("valid", "retries", "t_clock")
        }
        for k in ("kind", "source", "detail", "t_clock"):
            out[f"events/{k}"] = f["events"][k][()]
        out["trajectory/t_clock"] = f["trajectory/t_clock"][()]
        out["attrs"] = dict(f.attrs)
    return out


def run_line(out: str) -> tuple[int, int, int]:
    m = re.search(r"^  run: (\d+) of (\d+) planned postures completed, (\d+) valid", out, re.M)
    assert m, out
    return int(m[1]), int(m[2]), int(m[3])


def line(out: str, start: str) -> str:
    found = [s for s in out.splitlines() if s.startswith(start)]
    assert len(found) == 1, (start, out)
    return found[0]


def test_inspect_a_run_being_written_and_after_sigkill(tmp_path: Path) -> None:
    planned = 12
    camp = write_campaign(tmp_path, count=planned)
    run = tmp_path / "run.h5"
    proc = subprocess.Popen(
        [sys.executable, "-m", "daq.cli", "-q", "run", str(camp)],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for_postures(run, proc, 2, 120)
        live = inspect(run)
        writing = proc.poll() is None
    finally:
        proc.kill()
        proc.wait(10)
    # while the run writes the file
    assert writing, "the run ended before it was inspected"
    assert live.status == 0 and live.err == "", live.err
    done, of, _ = run_line(live.out)
    assert of == planned and 2 <= done < planned
    assert line(live.out, "  state: ").startswith(
        "  state: running (open for writing: being written, or its writer was killed)"
    )
    # after SIGKILL: the file as the killed writer left it
    after = inspect(run)
    assert after.status == 0 and after.err == "", after.err
    t = tables(run)
    n = len(t["postures/valid"])
    assert n >= done
    assert run_line(after.out) == (n, planned, int(t["postures/valid"].sum()))
    assert t["attrs"]["state"] == "running"
    assert "state: running (open for writing" in after.out
    # one session, from its start at clock 0 to its last posture, event or setpoint sent
    last = max(t[k].max() for k in ("postures/t_clock", "events/t_clock", "trajectory/t_clock"))
    # on the stepped clock, whose host times are those of a real-time run: a killed writer
    # recorded no achieved clock ratio, so no wall time is told
    stepped = f"  duration: {last:.1f} s on the stepped clock (1 session)"
    assert line(after.out, "  duration: ") == stepped


def _finished_with_faults(d: Path) -> Path:
    """Two postures; half the encoder frames lost from 0.5 s to 1.9 s of rig time, a
    SequenceGap retried once then skipped: the first posture is skipped after a retry, the
    second retried once and valid."""
    drop = {"kind": "drop", "target": "encoder", "start": 0.5, "duration": 1.4}
    camp = write_campaign(
        d,
        count=2,
        faults=[drop | {"probability": 0.5}],
        policy={"sequence_gap": {"action": "retry", "retries": 1, "then": "skip"}},
    )
    r = daq_run(d, str(camp))
    assert r.status == 0, r.err
    return d / "run.h5"


def test_inspect_a_finished_run_with_faults(tmp_path: Path) -> None:
    run = _finished_with_faults(tmp_path / "faults")
    r = inspect(run)
    assert r.status == 0 and r.err == "", r.err
    t = tables(run)
    valid = t["postures/valid"]
    assert valid.tolist() == [False, True]  # the scenario as planned
    assert run_line(r.out) == (2, 2, 1)
    retried = int(np.sum(t["postures/retries"] > 0))
    kinds = [k.decode() for k in t["events/kind"]]
    sources = [s.decode() for s in t["events/source"]]
    details = [d.decode() for d in t["events/detail"]]
    faults = [d for k, s, d in zip(kinds, sources, details, strict=True) if k == "fault"]
    actions = Counter(d.rsplit(": ", 1)[1] for d in faults)
    by_kind = Counter(k for d in faults for k in set(d.rsplit(": ", 1)[0].split(",")))
    retries = sum(1 for k, s in zip(kinds, sources, strict=True) if k == "retry" and s == "runtime")
    assert line(r.out, "  run: ").endswith(
        f"1 not valid (skipped: SequenceGap 1), {retried} retried ({retries} retries in all)"
    )
    assert actions["skip"] == 1 and by_kind["SequenceGap"] == len(faults)
    shown = line(r.out, "  faults: ")
    assert shown.startswith(f"  faults: {len(faults)} faulty windows (")
    for action, count in actions.items():
        assert f"{action} {count}" in shown
    for kind, count in by_kind.items():
        assert f"{kind} {count}" in shown.split("by kind: ")[1]
    health = Counter(k for k in kinds if k in DRIVER_KINDS)
    assert line(r.out, "  health events of the drivers: ").count(",") == len(health) - 1
    assert f"SequenceGap {health['SequenceGap']}" in line(r.out, "  health events")
    assert line(r.out, "  state: ") == "  state: complete"
    # the wall time a stepped run took: its clock time over the clock ratio it recorded
    m = re.fullmatch(
        r"  duration: ([\d.]+) s on the stepped clock, ([\d.]+) s of wall time \(1 session\)",
        line(r.out, "  duration: "),
    )
    assert m, r.out
    ratio = float(t["attrs"]["clock_ratio"])
    # (both printed to 0.1 s: the clock time's rounding divided by the ratio, and the wall's own)
    assert ratio > 1 and abs(float(m[2]) - float(m[1]) / ratio) <= 0.05 + 0.05 / ratio + 1e-9
    # a truncated copy is bad input: one line, exit status 2
    cut = tmp_path / "cut.h5"
    data = run.read_bytes()
    cut.write_bytes(data[: len(data) * 6 // 10])
    bad = inspect(cut)
    assert bad.status == 2 and bad.out == ""
    assert bad.err.startswith("daq: error: ") and bad.err.count("\n") == 1, bad.err


def test_inspect_a_run_a_fault_stopped(tmp_path: Path) -> None:
    """The LVDT driven past its stroke for 0.1 s during the first move: a DeviceFault, which
    aborts the run at its first posture (exit status 3); the file says it stopped and how to
    continue."""
    offset = {"kind": "offset", "target": "meter", "start": 0.5, "duration": 0.1}
    camp = write_campaign(tmp_path, count=2, faults=[offset | {"magnitude": 0.02}])
    r = daq_run(tmp_path, str(camp))
    assert r.status == 3, r.err
    run = tmp_path / "run.h5"
    out = inspect(run)
    assert out.status == 0 and out.err == "", out.err
    assert run_line(out.out) == (0, 2, 0)
    assert line(out.out, "  faults: ").startswith("  faults: 1 faulty window (abort 1); by kind: ")
    assert "DeviceFault 1" in line(out.out, "  faults: ")
    assert line(out.out, "  state: ").startswith(
        f"  state: stopped (continue with: daq run --resume {run})"
    )


def test_inspect_a_synthetic_run_with_a_calibration(tmp_path: Path) -> None:
    run = tmp_path / "synth.h5"
    synth = run_in_process(
        ["synth", str(run), "--model", str(EXAMPLE), "--postures", "40", "--seed", "3"], tmp_path
    )
    assert synth.status == 0, synth.err
    before = inspect(run)
    assert before.status == 0, before.err
    assert "  postures: 40, valid " in before.out
    assert "  run: " not in before.out and "calibration" not in before.out
    ident = run_in_process(["identify", str(run), "--holdout", "0.25", "--save"], tmp_path)
    assert ident.status == 0, ident.err
    r = inspect(run)
    assert r.status == 0, r.err
    # what inspect said before, and the calibration's figures from its summary
    assert set(before.out.splitlines()) <= set(r.out.splitlines())
    with h5py.File(run, "r") as f:
        s = json.loads(f["calibration/001/summary"][()])

    def mm(k: str) -> str:
        xyz = " ".join(f"{s[k][c] * 1e3:.4g}" for c in "xyz")
        return f"{xyz} mm, {np.degrees(s[k]['phi']):.4g} deg"

    assert line(r.out, "  calibration 001: ") == (
        f"  calibration 001: {s['method']} from {s['n_postures']} postures "
        f"({s['n_holdout']} held out); RMS x y z, phi before {mm('rms_before')}, "
        f"after {mm('rms_after')}, hold-out RMS after {mm('holdout_rms_after')}"
    )
