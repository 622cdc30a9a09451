"""The default campaign (examples/campaign.toml, what `make demo` runs) end to end on the stepped
clock: nearly every posture valid, no overtravel in the simulator, every executed setpoint
recomputed with calib inside the subspace and the strokes, Table I at the noise floor."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from calib import forward_kinematics
from daq.campaign import load_campaign
from sequencer.plan import make_plan
from sequencer.subspace import evaluate

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.slow


def test_the_default_campaign_end_to_end(tmp_path: Path) -> None:
    camp = ROOT / "examples" / "campaign.toml"
    r = subprocess.run(
        [sys.executable, "-m", "daq.cli", "run", str(camp), "--out", "run.h5", "-q"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    run = tmp_path / "run.h5"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "daq.cli",
            "identify",
            str(run),
            "--holdout",
            "0.2",
            "--json",
            "id.json",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    with h5py.File(run, "r") as f:
        valid = f["postures/valid"][()]
        counts = json.loads(f.attrs["sim_counts"])
        kinds = np.array([k.decode() for k in f["trajectory/kind"][()]])
        sent = f["trajectory/sliders"][()]
        assert f.attrs["state"] == "complete"
    assert len(valid) == 100 and valid.mean() >= 0.95
    assert counts["end"]["overtravel"] == 0
    # every command sent, recomputed by the nominal forward kinematics, is inside the subspace
    # with the campaign's margins and inside the strokes
    campaign = load_campaign(camp)
    plan = make_plan(campaign.plan_spec(), campaign.nominal)
    steps = sent[kinds != "hold"]
    fk = forward_kinematics(campaign.nominal, steps, np.broadcast_to(plan.start, (len(steps), 6)))
    assert fk.all_converged
    ev = evaluate(campaign.nominal, plan.limits, fk.poses, steps)
    assert ev.ok.all()
    # Table I after calibration at the noise floor (micrometres) on the held-out postures too,
    # from millimetres before
    doc = json.loads((tmp_path / "id.json").read_text())
    assert doc["n_holdout"] == 20
    for axis in ("x", "y", "z"):
        before, after = doc["holdout_rms_before"][axis], doc["holdout_rms_after"][axis]
        assert before > 1e-3 and after < 1e-5, (axis, before, after)  # m
    assert doc["holdout_rms_after"]["phi"] < 1e-4  # rad
