"""The paper's experiment on the simulated rig with `errors = "paper"`: Table I before and after
calibration with the paper's model (54 + 2 parameters, the identifier unchanged), side by side
with the paper's eight RMS figures; and `daq run` of the paper's campaign on the stepped clock,
whose recorded readings carry the effects.

Asserted (seed 1, 100 random postures): before calibration every RMS within a factor 1.5 of the
paper's; after calibration phi within a factor 1.5, and x, y, z between a quarter of the paper's
figures and 1.5 times them and at least 50 times what the same campaign gives without the
effects; the calibration lowers every RMS, y at least tenfold. The factor 1.5 is not asserted
for x, y, z after calibration, which this seed puts at 0.64, 1.13 and 0.36 mm against the
paper's 1.60, 3.61 and 0.90 mm (the README's Table I section says what accounts for them).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import h5py
import numpy as np
import pytest

from calib import (
    Geometry,
    IdentifyOptions,
    forward_kinematics,
    hexaslide,
    home_pose,
    identify,
    inverse_kinematics,
)
from calib.evaluation import compare
from daq.rigfile import load_rig
from sim_devices import synthesize, true_geometry
from sim_devices.effects import (
    LEG_EFFECTS,
    approach_directions,
    carriage,
    device_signals,
    from_table,
    leg_offsets,
    robot_joints,
)

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
# the paper's Table I, RMS: x, y, z (mm), phi (deg)
PAPER_BEFORE = np.array([6.31, 34.84, 3.75, 0.76])
PAPER_AFTER = np.array([1.60, 3.61, 0.90, 0.42])
TO_PAPER_UNITS = np.array([1e3, 1e3, 1e3, np.degrees(1.0)])


def table1(errors: str, seed: int = 1, n: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """RMS before and after calibration (mm, deg) of a campaign of n random postures. On the
    paper's rig Gauss-Newton needs more than its default 100 evaluations (157 here): the fit
    cannot explain the effects and crawls along a shallow valley."""
    nominal = hexaslide()
    camp = synthesize(nominal, n, seed, errors=errors)
    m = camp.measurements.subset(camp.valid)
    r = identify(nominal, m, IdentifyOptions(max_nfev=400))
    assert r.success and r.n_used == len(m) >= 0.8 * n  # 82 of 100 inside the LVDT range
    c = compare(nominal, r.identified, m)
    return c.before.rms * TO_PAPER_UNITS, c.after.rms * TO_PAPER_UNITS


def test_table1_before_and_after_with_the_papers_imperfections() -> None:
    before, after = table1("paper")
    ratio_before = before / PAPER_BEFORE
    assert np.all((ratio_before > 1 / 1.5) & (ratio_before < 1.5)), ratio_before
    ratio_after = after / PAPER_AFTER
    assert 1 / 1.5 < ratio_after[3] < 1.5, ratio_after
    assert np.all((ratio_after[:3] > 1 / 4) & (ratio_after[:3] < 1.5)), ratio_after
    # the effects, not the noise, are what the calibration stops at
    _, ideal = table1("table1")
    assert np.all(after > 50 * ideal), after / ideal
    # the calibration still removes most of the error, as in the paper
    assert np.all(after < before)
    assert after[1] < 0.1 * before[1]


# -- daq run of the paper's campaign -------------------------------------------------------------


@pytest.fixture
def paper_sim(monkeypatch: pytest.MonkeyPatch) -> None:
    """The in-process simulator of a rig file with its `errors` preset and `[sim.effects]`:
    `daq.simulated` builds the true rig and the simulator's configuration from `[sim]`; where it
    does not pass `errors = "paper"` and the effects on, they are passed here, through the same
    functions (`sim_devices.effects.from_table`)."""
    import daq.simulated as simulated

    rig = load_rig(EXAMPLES / "paper-rig.toml")
    if simulated.sim_config(rig).effects.active:
        return
    base = simulated.sim_config

    def true_rig(rig) -> Geometry:
        s = rig.spec.sim
        model = from_table(s.errors, s.effects.table()).errors
        return true_geometry(rig.nominal, model, np.random.default_rng(s.seed))

    def sim_config(rig):
        s = rig.spec.sim
        fx = from_table(s.errors, s.effects.table()).effects
        return dataclasses.replace(base(rig), effects=fx)

    monkeypatch.setattr(simulated, "true_rig", true_rig)
    monkeypatch.setattr(simulated, "sim_config", sim_config)


def test_daq_run_of_the_paper_campaign_records_the_effects(tmp_path: Path, paper_sim) -> None:
    """A short `daq run` of examples/paper-campaign.toml on the stepped clock (16 postures): the
    rotary encoder's recorded angle is not the Euler phi of the true pose but what
    `effects.device_signals` says the encoder reads there, off the Euler phi by up to tenths of
    a degree; the LVDT and inclinometer readings are the effects' too."""
    from daq.cli import main

    out = tmp_path / "paper.h5"
    code = main(
        [
            "run",
            str(EXAMPLES / "paper-campaign.toml"),
            "--out",
            str(out),
            "-q",
            "--no-identify",
            "--set",
            "postures.count=16",
            "--set",
            "identify.enabled=false",
        ]
    )
    assert code == 0
    with h5py.File(out, "r") as f:
        assert f.attrs["state"] == "complete"
        truth = Geometry.loads(f["sim/truth"][()].decode())
        valid = f["postures/valid"][()]
        rows = {
            k: f[f"postures/{k}"][()][valid] for k in ("joints", "phi", "lvdt", "alpha", "beta")
        }
        pose_cmd = f["postures/pose_cmd"][()][valid]
    assert len(rows["phi"]) >= 14
    rig = load_rig(EXAMPLES / "paper-rig.toml")
    fx = from_table(rig.spec.sim.errors, rig.spec.sim.effects.table()).effects
    # the true pose: the carriages stand off the motors' readings by the screws' lead error and
    # the backlash of the move into the posture, the legs' effects act at the pose (the thermal
    # drift of a run this short is nil)
    home = inverse_kinematics(rig.nominal, home_pose(rig.nominal)[None])[0]
    approach = approach_directions(rows["joints"], home)
    t = np.zeros(len(pose_cmd))
    rigid = dataclasses.replace(fx, **dict.fromkeys(LEG_EFFECTS))
    fk = forward_kinematics(truth, robot_joints(rows["joints"], approach, t, rigid), pose_cmd)
    for _ in range(2):  # the legs' play, stretch and bowed rails, at the pose they act at
        legs = leg_offsets(truth, carriage(rows["joints"], approach, fx), fk.poses, fx)
        fk = forward_kinematics(
            truth, robot_joints(rows["joints"], approach, t, fx, legs), fk.poses
        )
    assert np.all(fk.converged)
    sig = device_signals(truth, fk.poses, t, fx)
    coupling = rows["phi"] - fk.poses[:, 5]
    assert np.sqrt(np.mean(coupling**2)) > 1e-3  # rad: far above the encoder's 48 urad count
    np.testing.assert_allclose(rows["phi"], sig.phi, atol=1e-4)
    np.testing.assert_allclose(rows["alpha"], sig.alpha, atol=1e-4)
    np.testing.assert_allclose(rows["beta"], sig.beta, atol=1e-4)
    np.testing.assert_allclose(rows["lvdt"], sig.lvdt, atol=5e-5)
