"""`postures.adapt` in `daq run`: the first stage, an intermediate identification, the second stage
planned on the updated model and recorded; a run killed in its second stage resumes with the
same second stage planned again."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from daq.adapt import second_stage
from daq.campaign import load_campaign
from daq.overrides import parse_override
from daq.runfile import read_run
from sequencer.plan import make_plan
from tests.test_run import check_complete, postures_in, wait_for_postures

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.slow

SETS = [
    "--set", "rig.sim.speed=max",
    "--set", "postures.count=24",
    "--set", "postures.adapt.enabled=true",
    "--set", "postures.adapt.count=16",
]  # fmt: skip


def test_adaptive_run_killed_in_its_second_stage_resumes(tmp_path: Path) -> None:
    run = tmp_path / "run.h5"
    args = ["run", str(ROOT / "examples" / "quick-campaign.toml"), "--out", str(run), *SETS]
    proc = subprocess.Popen(
        [sys.executable, "-m", "daq.cli", *args, "--no-identify", "-q"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for_postures(run, proc, 19, limit=240)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
    killed_at = postures_in(run)
    assert 19 <= killed_at < 24
    with h5py.File(run, "r", swmr=True, libver=("v110", "v114")) as f:
        stages = [s.decode() for s in f["plan/postures/stage"][()]]
        recorded_rest = f["plan/postures/pose"][16:]
    assert stages == ["first"] * 16 + ["rest"] * 8
    r = subprocess.run(
        [sys.executable, "-m", "daq.cli", "run", "--resume", str(run), "-q"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    with h5py.File(run, "r") as f:
        assert f.attrs["state"] == "complete" and f.attrs["planned"] == 24
        np.testing.assert_array_equal(f["plan/postures/pose"][16:], recorded_rest)
        assert len(f["plan/postures/pose"]) == 24  # the second stage recorded once
        kinds = [k.decode() for k in f["events/kind"][()]]
        assert kinds.count("adapt") == 2  # identified and planned once, before the kill
        assert "calibration" in f
    # the second stage's approach (from where the new simulator stood) is checked on its plan
    campaign = load_campaign(
        ROOT / "examples" / "quick-campaign.toml", [parse_override(t) for t in SETS[1::2]]
    )
    first = make_plan(campaign.plan_spec(), campaign.nominal)
    data = read_run(run)
    rest = second_stage(campaign, first, data.measurements.subset(np.arange(16)), data.valid[:16])
    check_complete(run, 24, plan=rest)
