"""`daq run` end to end on the in-process simulated rig: a small campaign stopped by SIGKILL or
SIGINT at a posture, resumed to the end, identified; and the refusals of bad runs."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from daq.runfile import read_run
from tests.conftest import EXAMPLE, ROOT

pytestmark = pytest.mark.slow

N = 20


def small_campaign(tmp_path: Path) -> Path:
    """The quick example campaign (20 random postures, boards at 250 Hz, 1.5x real time), copied
    with its rig and geometry so that its output lands in `tmp_path`."""
    for name in ("quick-campaign.toml", "quick-rig.toml", "hexaslide.toml"):
        shutil.copy(ROOT / "examples" / name, tmp_path / name)
    camp = tmp_path / "campaign.toml"
    text = (tmp_path / "quick-campaign.toml").read_text()
    assert f"count = {N}" in text
    camp.write_text(text.replace('output = "quick.h5"', 'output = "run.h5"'))
    (tmp_path / "quick-campaign.toml").unlink()
    return camp


def daq(*args: str, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "daq.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout,
    )


def start(tmp_path: Path, camp: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "daq.cli", "run", str(camp), "--no-identify"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def postures_in(path: Path) -> int:
    try:
        with h5py.File(path, "r", swmr=True, libver=("v110", "v114")) as f:
            return int(f["postures/valid"].shape[0])
    except (OSError, KeyError):
        return 0


def wait_for_postures(path: Path, proc: subprocess.Popen[str], n: int, limit: float) -> int:
    t_end = time.monotonic() + limit
    while time.monotonic() < t_end and proc.poll() is None:
        done = postures_in(path)
        if done >= n:
            return done
        time.sleep(0.1)
    raise AssertionError(f"the run did not reach {n} postures (exit {proc.poll()})")


def check_complete(run: Path, n: int = N, plan: Any = None) -> None:
    """n postures in plan order, no duplicate, >= 95 % valid, executed setpoints as planned."""
    data = read_run(run)
    assert len(data.measurements) == n
    assert np.mean(data.valid) >= 0.95
    with h5py.File(run, "r") as f:
        order = f["postures/plan_index"][()]
        assert order.tolist() == list(range(n))
        planned = {
            int(m): q
            for m, q in zip(
                f["plan/setpoints/move"][()], f["plan/setpoints/sliders"][()], strict=True
            )
        }
        sent_moves = f["trajectory/move"][()]
        sent = f["trajectory/sliders"][()]
        assert f.attrs["state"] == "complete"
    # every planned setpoint sent is one of its move's; an approach (a resumed run's way from
    # where the axes stood) is inside the subspace by the nominal model, as the plan's are
    by_move: dict[int, list[np.ndarray]] = {}
    with h5py.File(run, "r") as f:
        for m, q in zip(f["plan/setpoints/move"][()], f["plan/setpoints/sliders"][()], strict=True):
            by_move.setdefault(int(m), []).append(q)
        kinds = np.array([k.decode() for k in f["trajectory/kind"][()]])
    assert set(kinds) <= {"setpoint", "approach", "again"}
    for m, q, kind in zip(sent_moves, sent, kinds, strict=True):
        if kind != "approach":
            assert any(np.array_equal(q, p) for p in by_move[int(m)]), f"move {m}: {q} not planned"
    assert planned
    inside_subspace(run, sent[kinds == "approach"], plan)


def inside_subspace(run: Path, sliders: np.ndarray, plan: Any = None) -> None:
    """Recomputed with calib (forward kinematics of the plan's model) and the plan's limits (by
    default the plan of the campaign the run recorded): every one of these commanded slider
    positions is inside the subspace and the strokes."""
    from calib import forward_kinematics
    from daq.campaign import loads_campaign
    from sequencer.plan import make_plan
    from sequencer.subspace import evaluate

    if len(sliders) == 0:
        return
    with h5py.File(run, "r") as f:
        text = f["campaign"][()].decode()
        source = f.attrs["campaign_path"]
    if plan is None:
        campaign = loads_campaign(text, source)
        plan = make_plan(campaign.plan_spec(), campaign.nominal)
    guess = np.broadcast_to(plan.start, (len(sliders), 6))
    fk = forward_kinematics(plan.model, sliders, guess)
    assert fk.all_converged
    assert evaluate(plan.model, plan.limits, fk.poses, sliders).ok.all()


def test_sigkill_then_resume_completes_the_plan(tmp_path: Path) -> None:
    camp = small_campaign(tmp_path)
    run = tmp_path / "run.h5"
    proc = start(tmp_path, camp)
    kill_at = int(np.random.default_rng(7).integers(3, N - 5))
    try:
        wait_for_postures(run, proc, kill_at, 300)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    before = read_run(run)
    k = len(before.measurements)
    assert k >= kill_at
    r = daq("run", "--resume", str(run), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    check_complete(run)
    after = read_run(run)
    # the postures completed before the kill are intact
    assert np.array_equal(after.measurements.joints[:k], before.measurements.joints, equal_nan=True)
    assert np.array_equal(after.valid[:k], before.valid)
    # identified at the noise floor: micrometres after calibration, from tens of mm before
    assert after.calibrations
    with h5py.File(run, "r") as f:
        summary = json.loads(f[f"calibration/{after.calibrations[-1]}/summary"][()])
    assert max(summary["rms_after"][k] for k in "xyz") < 2e-5  # m
    assert max(summary["rms_before"][k] for k in "xyz") > 1e-3
    # a finished run is not resumed again
    again = daq("run", "--resume", str(run), cwd=tmp_path)
    assert again.returncode == 2 and "finished" in again.stderr
    assert len(again.stderr.strip().splitlines()) == 1


def test_sigint_stops_at_a_posture_boundary_and_resumes(tmp_path: Path) -> None:
    camp = small_campaign(tmp_path)
    run = tmp_path / "run.h5"
    proc = start(tmp_path, camp)
    wait_for_postures(run, proc, 2, 300)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert time.monotonic() - t0 < 5.0
    assert err.strip().splitlines()[-1] == "daq: error: interrupted"
    k = len(read_run(run).measurements)
    assert 2 <= k < N
    r = daq("run", "--resume", str(run), "--no-identify", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    check_complete(run)


def test_bad_runs_are_refused_and_nothing_is_written(tmp_path: Path) -> None:
    camp = small_campaign(tmp_path)
    existing = tmp_path / "run.h5"
    existing.write_bytes(b"not yours")
    r = daq("run", str(camp), cwd=tmp_path)
    assert r.returncode == 2 and "exists" in r.stderr, r.stderr
    assert existing.read_bytes() == b"not yours"
    r = daq("run", "--resume", str(existing), cwd=tmp_path)
    assert r.returncode == 2 and "not an HDF5 file" in r.stderr, r.stderr
    synth = tmp_path / "synth.h5"
    assert (
        daq(
            "synth", str(synth), "--model", str(EXAMPLE), "--postures", "20", cwd=tmp_path
        ).returncode
        == 0
    )
    r = daq("run", "--resume", str(synth), cwd=tmp_path)
    assert r.returncode == 2 and "not a run of daq run" in r.stderr, r.stderr
    r = daq("run", str(camp), "--set", "postures.count=0", "--out", "x.h5", cwd=tmp_path)
    assert r.returncode == 2 and "postures.count" in r.stderr, r.stderr
    for r in (daq("run", cwd=tmp_path),):
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.h5").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "campaign.toml",
        "hexaslide.toml",
        "quick-rig.toml",
        "run.h5",
        "synth.h5",
    ]
    assert os.path.getsize(existing) == len(b"not yours")


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out += [int(c) for c in text]
    return out


def test_a_simulator_child_dies_with_its_parent(tmp_path: Path) -> None:
    rig = (
        (ROOT / "examples" / "rig.toml")
        .read_text()
        .replace('backend = "sim"', 'backend = "sim-process"')
    )
    (tmp_path / "rig.toml").write_text(rig)
    shutil.copy(EXAMPLE, tmp_path / "hexaslide.toml")
    proc = subprocess.Popen(
        [sys.executable, "-m", "daq.cli", "probe", "rig.toml", "--seconds", "60"],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        t_end = time.monotonic() + 60
        kids: list[int] = []
        while not kids and time.monotonic() < t_end:
            time.sleep(0.1)
            kids = _children(proc.pid)
        assert kids, "no simulator child started"
        time.sleep(1.0)  # let it get going
    finally:
        proc.kill()
        proc.wait(10)
    t_end = time.monotonic() + 10
    while time.monotonic() < t_end and any(Path(f"/proc/{k}").exists() for k in kids):
        time.sleep(0.1)
    alive = [k for k in kids if Path(f"/proc/{k}").exists()]
    for k in alive:  # do not leave it behind if the test fails
        os.kill(k, signal.SIGKILL)
    assert not alive, "the simulator outlived its parent"
