"""Recovery moves (daq.recovery) and a guard stop in a run: the axes only ever travel along
checked paths, and every command is in /trajectory."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from calib import device_readings, forward_kinematics, inverse_kinematics
from daq.campaign import load_campaign
from daq.campaign_run import moves_of
from daq.recovery import ON_PATH, approach, retreat
from sequencer.plan import make_plan
from sequencer.subspace import evaluate

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


@pytest.fixture(scope="module")
def quick_plan():
    campaign = load_campaign(EXAMPLES / "quick-campaign.toml")
    return campaign, make_plan(campaign.plan_spec(), campaign.nominal)


def test_retreat_runs_the_move_backwards_to_its_start(quick_plan) -> None:
    _, plan = quick_plan
    move = moves_of(plan)[3]
    k = len(move.sliders) // 2
    back = retreat(move, move.sliders[k] + 2e-4)  # held 0.2 mm off setpoint k
    assert back is not None
    np.testing.assert_array_equal(back.sliders[:-1], move.sliders[k - 1 :: -1])
    np.testing.assert_array_equal(back.sliders[-1], move.start_sliders)
    # the forward time law backwards: the same steps between the same setpoints
    fwd = np.diff(np.concatenate([[0.0], move.times[: k + 1]]))
    assert np.all(np.diff(back.times) > 0) and back.times[0] == 0.0
    np.testing.assert_allclose(np.diff(back.times), fwd[:k][::-1], atol=1e-12)
    # off the path (2 mm from every setpoint): no retreat
    assert retreat(move, move.sliders[k] + 2 * ON_PATH) is None


def test_approach_from_home_is_checked_and_ends_on_the_posture(quick_plan) -> None:
    _, plan = quick_plan
    move = moves_of(plan)[7]
    home = inverse_kinematics(plan.model, plan.start[None])[0]
    mv = approach(plan, move, home)
    np.testing.assert_allclose(mv.sliders[-1], plan.sliders[7], atol=1e-9)
    fk = forward_kinematics(
        plan.model, mv.sliders, np.broadcast_to(move.pose_cmd, (len(mv.sliders), 6))
    )
    assert fk.all_converged
    assert evaluate(plan.model, plan.limits, fk.poses, mv.sliders).ok.all()
    assert np.all(np.diff(mv.times) > 0)


def _guarded_run(tmp_path: Path) -> Path:
    """A 4-posture quick campaign on the stepped clock whose inclinometer reads alpha at about
    26 deg for 0.3 s during the second posture's move (a baseline run of the same campaign finds
    when, and the nominal model what alpha then is)."""
    rig = (EXAMPLES / "quick-rig.toml").read_text()
    rig = rig.replace('geometry = "hexaslide.toml"', f'geometry = "{EXAMPLES / "hexaslide.toml"}"')
    rig = rig.replace("speed = 1.5", 'speed = "max"')
    camp = (
        (EXAMPLES / "quick-campaign.toml")
        .read_text()
        .replace('rig = "quick-rig.toml"', 'rig = "rig.toml"')
    )
    camp += '\n[faults]\nguard_stop = { action = "retry", retries = 2, then = "skip" }\n'
    (tmp_path / "campaign.toml").write_text(camp)
    sets = ["--set", "postures.count=4", "--set", "identify.enabled=false", "-q"]

    def run(out: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "daq.cli", "run", "campaign.toml", "--out", out, *sets],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=300,
        )

    (tmp_path / "rig.toml").write_text(rig)
    r = run("base.h5")
    assert r.returncode == 0, r.stderr
    with h5py.File(tmp_path / "base.h5", "r") as f:
        t, move = f["trajectory/t_clock"][()], f["trajectory/move"][()]
        q = f["trajectory/sliders"][()]
    on = np.flatnonzero(move == 1)
    i = on[len(on) // 4]
    start = float(t[i])
    # the inclinometer's alpha then, by the nominal model (within about a degree of the truth)
    g = load_campaign(tmp_path / "campaign.toml").nominal
    pose = forward_kinematics(g, q[i][None]).poses
    _, alpha, _ = device_readings(g, pose[:, :3])
    offset = math.radians(26.0) - float(alpha[0])  # past the guard's 22 deg, inside the ADC's 30
    fault = (
        f'\n[[sim.faults]]\nkind = "offset"\ntarget = "adc"\nchannel = 0\nstart = {start}\n'
        f"duration = 0.3\nmagnitude = {offset}\n"
    )
    (tmp_path / "rig.toml").write_text(rig + fault)
    r = run("run.h5")
    assert r.returncode == 0, r.stderr
    return tmp_path / "run.h5"


def test_a_guard_stop_retreats_along_the_move_and_the_retry_measures(
    tmp_path: Path, quick_plan
) -> None:
    campaign, plan = quick_plan
    out = _guarded_run(tmp_path)
    with h5py.File(out, "r") as f:
        kinds = [k.decode() for k in f["events/kind"][()]]
        posture = f["events/posture"][()]
        tr_kind = np.array([k.decode() for k in f["trajectory/kind"][()]])
        tr_move = f["trajectory/move"][()]
        tr_q = f["trajectory/sliders"][()]
        valid = f["postures/valid"][()]
        retries = f["postures/retries"][()]
        planned = f["plan/setpoints/sliders"][()]
    guard = [i for i, k in enumerate(kinds) if k == "GuardStop"]
    assert guard and all(posture[i] == 1 for i in guard)
    assert "retreat" in kinds
    assert valid.all() and retries[1] >= 1 and retries[0] == 0
    # every command is recorded: the hold where the guard stopped, the way back, the move again
    on_move = tr_kind[tr_move == 1].tolist()
    first = on_move.index("hold")
    assert on_move[:first] == ["setpoint"] * first
    assert on_move[first + 1] == "retreat" and on_move[-1] == "setpoint"
    # every command recomputed with calib: the planned and retreat setpoints are the plan's own,
    # inside the subspace with its margins; the hold is within ON_PATH of a planned setpoint
    g = campaign.nominal
    steps = tr_kind != "hold"
    fk = forward_kinematics(g, tr_q[steps], np.broadcast_to(plan.start, (int(steps.sum()), 6)))
    assert fk.all_converged
    assert evaluate(g, plan.limits, fk.poses, tr_q[steps]).ok.all()
    home = inverse_kinematics(g, plan.start[None])
    known = np.vstack([planned, home])
    for q in tr_q[steps]:
        assert np.min(np.max(np.abs(known - q), axis=1)) < 1e-12
    for q in tr_q[~steps]:
        assert np.min(np.max(np.abs(planned - q), axis=1)) <= ON_PATH
