"""The extended device model (calib.extension): exact derivatives against central differences,
the paper's model at the nominal extension, recovery of known extension parameters from
measurements synthesised by the extended model itself with the sensor table's noise, fixing and
weak parameters, and `daq identify --model-extension`."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from calib import IdentifyOptions, forward_kinematics, identify, inverse_kinematics
from calib.errors import IdentificationError, InputError
from calib.evaluation import compare, split_holdout
from calib.extension import (
    EXTENSION_NAMES,
    GROUPS,
    N_EXTENSION,
    device_errors,
    extended_readings,
    parse_extensions,
)
from calib.extension_identify import ExtendedFkProblem, extended_compare
from calib.kinematics import pose_jacobian
from calib.measurements import Measurements, SensorNoise
from calib.model import pose_error_whitening, pose_errors
from calib.parameters import ParameterSpace
from calib.workspace import Workspace, sample_postures
from sim_devices.truth import ErrorModel, true_geometry
from tests.conftest import EXAMPLE, RIGS

ALL = tuple(GROUPS)


def qvec(**values: float) -> np.ndarray:
    """An extension vector from name=value pairs (dots as double underscores)."""
    q = np.zeros(N_EXTENSION)
    for name, v in values.items():
        q[EXTENSION_NAMES.index(name.replace("__", "."))] = v
    return q


# a device with offsets of tenths of a millimetre, pin 3 turned by a few tenths of a degree, an
# inclinometer turned by tenths of a degree with cross-axis terms of a few parts per thousand,
# and an LVDT 0.6 % off its data sheet's scale
TRUE_Q = qvec(
    ujoint__upper=0.3e-3,
    ujoint__lower=-0.2e-3,
    encoder__lower_axis=0.005,
    incl__misalign_x=0.002,
    incl__misalign_y=-0.0015,
    incl__misalign_z=0.004,
    incl__cross_axis=0.003,
    lvdt__scale=0.006,
    lvdt__cubic=-0.006,
)


def central(f, x: np.ndarray, h: float) -> np.ndarray:
    cols = []
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def campaign(g, truth, q, n: int, rng: np.random.Generator, ws=None) -> Measurements:
    """n postures measured on `truth` by the extended device q: servo control error 15 um, then
    the sensor table's noise on every reading (sliders 2 um, LVDT 3 um, inclinations 10 urad,
    encoder 14 urad)."""
    x = sample_postures(g, n, rng, ws)
    lam = inverse_kinematics(g, x) + rng.normal(0, 15e-6, (n, 6))
    fk = forward_kinematics(truth, lam, x)
    ok = fk.converged
    x, lam, poses = x[ok], lam[ok], fk.poses[ok]
    lvdt, alpha, beta, phi = extended_readings(truth, q, poses)
    k = len(x)
    noise = SensorNoise()
    return Measurements(
        lam + rng.normal(0, noise.joint, (k, 6)),
        lvdt + rng.normal(0, noise.lvdt, k),
        alpha + rng.normal(0, noise.inclination, k),
        beta + rng.normal(0, noise.inclination, k),
        phi + rng.normal(0, noise.phi, k),
        x,
    )


@pytest.fixture(params=["default", "vertical-rails"])
def rig(request):
    return RIGS[request.param]()


def test_device_error_derivatives_match_central_differences(rig) -> None:
    rng = np.random.default_rng(3)
    x = sample_postures(rig, 12, rng)
    lvdt, alpha, beta, phi = extended_readings(rig, TRUE_Q, x)
    m = Measurements(inverse_kinematics(rig, x), lvdt, alpha, beta, phi + 1e-3, x)
    q = TRUE_Q * 1.3
    R = rig.lvdt_range
    de = device_errors(rig.L0, rig.gamma, q, m, x, ALL, lvdt_range=R)

    def e(L0, gamma, qq, poses, mm=m):
        return device_errors(L0, gamma, qq, mm, poses, ALL, lvdt_range=R, jac=False).e

    num_q = central(lambda qq: e(rig.L0, rig.gamma, qq, x), q, 1e-6)
    np.testing.assert_allclose(de.d_extension, num_q, rtol=1e-6, atol=1e-9)
    num_dev = central(lambda v: e(v[0], v[1], q, x), np.array([rig.L0, rig.gamma]), 1e-6)
    np.testing.assert_allclose(de.d_device, num_dev, rtol=1e-6, atol=1e-9)
    num_pose = np.stack(
        [
            central(lambda xi, i=i: e(rig.L0, rig.gamma, q, xi[None], m.subset([i]))[0], x[i], 1e-6)
            for i in range(3)
        ]
    )
    np.testing.assert_allclose(de.d_pose[:3], num_pose, rtol=1e-6, atol=1e-9)


def test_problem_jacobian_matches_central_differences() -> None:
    """The whole weighted Jacobian, chain parameters through forward kinematics included."""
    g = RIGS["default"]()
    rng = np.random.default_rng(5)
    truth = true_geometry(g, ErrorModel(), rng)
    m = campaign(g, truth, TRUE_Q, 15, rng)
    space = ParameterSpace(g)
    p0 = space.to_vector(g)
    free = np.ones(56, dtype=bool)
    qfree = np.ones(N_EXTENSION, dtype=bool)
    poses0 = forward_kinematics(g, m.joints, m.pose_cmd).poses
    W = pose_error_whitening(g, m, np.linalg.inv(pose_jacobian(g, poses0)), SensorNoise())
    problem = ExtendedFkProblem(
        space, m, p0, free, np.zeros(N_EXTENSION), qfree, ALL, poses0, W, SensorNoise()
    )
    x = np.concatenate([space.to_vector(truth), TRUE_Q * 0.7])
    x = x + rng.normal(0, 1e-4, x.size)
    J = problem.jac(x)
    num = central(problem.fun, x, 1e-7)
    scale = np.abs(num).max(axis=0) + 1e-300
    assert np.max(np.abs(J - num) / scale) < 1e-4


def test_nominal_extension_is_the_paper_model() -> None:
    g = RIGS["default"]()
    rng = np.random.default_rng(2)
    truth = true_geometry(g, ErrorModel(), rng)
    m = campaign(g, truth, np.zeros(N_EXTENSION), 20, rng)
    e_paper, fk = pose_errors(g, m)
    for groups in ((), ("ujoint", "lvdt"), ("ujoint", "encoder", "lvdt")):
        e = device_errors(
            g.L0, g.gamma, np.zeros(N_EXTENSION), m, fk.poses, groups, lvdt_range=g.lvdt_range
        ).e
        if "encoder" in groups:  # the encoder reads what the chain's housing sets
            e, e_paper = e[:, :3], e_paper[:, :3]
        np.testing.assert_allclose(e, e_paper, rtol=0, atol=1e-14)
    # the encoder reads the Euler phi while link and platform are level, and departs from it
    # as they tilt
    level = np.tile([0.0, 0.0, g.L0, 0.0, 0.0, 0.1], (3, 1))
    phi = extended_readings(g, np.zeros(N_EXTENSION), level)[3]
    np.testing.assert_allclose(phi, 0.1, atol=1e-14)
    spin = []
    for tilt in (0.01, 0.02, 0.04):
        tilted = level + [tilt * g.L0, tilt * g.L0, 0, tilt, -tilt, 0]
        spin.append(np.abs(extended_readings(g, np.zeros(N_EXTENSION), tilted)[3] - 0.1)[0])
    assert 1e-5 < spin[0] < spin[1] < spin[2]
    assert spin[2] / spin[1] == pytest.approx(4, rel=0.1)  # second order in the tilts


def test_extended_readings_invert_the_model(rig) -> None:
    x = sample_postures(rig, 30, np.random.default_rng(9))
    lvdt, alpha, beta, phi = extended_readings(rig, TRUE_Q, x)
    m = Measurements(np.zeros((30, 6)), lvdt, alpha, beta, phi)
    e = device_errors(rig.L0, rig.gamma, TRUE_Q, m, x, ALL, lvdt_range=rig.lvdt_range, jac=False).e
    assert np.max(np.abs(e)) < 1e-13


def test_parse_extensions() -> None:
    assert parse_extensions("encoder, ujoint") == ("ujoint", "encoder")
    assert parse_extensions("all") == ALL
    with pytest.raises(InputError, match="not a model extension"):
        parse_extensions("ujoint,sag")


@pytest.mark.parametrize("rig_name,seed", [("default", 1), ("vertical-rails", 2)])
def test_recovers_known_extension_within_four_sigma(rig_name: str, seed: int) -> None:
    """Measurements synthesised by the extended model: the extended identification reaches the
    noise floor on a hold-out set, every extension parameter lies within 4 sigma of its true
    value, and the paper's model is left far above (its hold-out errors are millimetres)."""
    g = RIGS[rig_name]()
    rng = np.random.default_rng(seed)
    truth = true_geometry(g, ErrorModel(), rng)
    train, hold = campaign(g, truth, TRUE_Q, 150, rng), campaign(g, truth, TRUE_Q, 60, rng)
    r = identify(g, train, IdentifyOptions(extension=ALL))
    x = r.extension
    assert r.success and x is not None
    z = (x.value - TRUE_Q) / x.std
    assert np.all(np.abs(z) < 4), dict(zip(EXTENSION_NAMES, z, strict=True))
    after = extended_compare(g, r.identified, x, hold).after.rms
    assert np.all(after[:3] < 20e-6) and after[3] < 1e-4
    # the paper's model at the extended fit's geometry: what ignoring the device costs
    paper = compare(g, r.identified, hold).after.rms
    assert np.all(paper[:3] > 5 * after[:3])
    # the 56 are recovered too
    truth_p = ParameterSpace(g).to_vector(truth)
    zp = (r.p_identified - truth_p) / r.std
    assert np.all(np.abs(zp) < 5)


def test_fixed_and_weak_extension_parameters() -> None:
    """A campaign that hardly tilts link or platform: the inclinometer's cross-axis term then
    acts as gamma does; it is reported weak, and fixing it leaves a well-posed problem."""
    g = RIGS["default"]()
    rng = np.random.default_rng(4)
    truth = true_geometry(g, ErrorModel(), rng)
    m = campaign(g, truth, TRUE_Q, 120, rng, Workspace(tilt_limit_deg=1.0, platform_tilt_deg=0.5))
    r = identify(g, m, IdentifyOptions(extension=ALL))
    x = r.extension
    weak = set(x.weak)
    assert "incl.cross_axis" in weak
    assert any(a == "incl.cross_axis" for a, _, _ in x.correlated(0.99))
    r2 = identify(g, m, IdentifyOptions(extension=ALL, fixed=tuple(sorted(weak))))
    x2 = r2.extension
    for name in weak:
        k = EXTENSION_NAMES.index(name)
        assert not x2.free[k] and x2.value[k] == 0.0 and np.isnan(x2.std[k])
    assert not set(x2.weak) & weak
    assert r2.identifiability.n_free == r.identifiability.n_free - len(weak)
    # only the selected groups are in the model
    r3 = identify(g, m, IdentifyOptions(extension=("ujoint",)))
    assert r3.extension.active.sum() == 2 and r3.extension.free.sum() == 2
    with pytest.raises(IdentificationError, match="fk method"):
        identify(g, m, IdentifyOptions(method="ik-residual", extension=("ujoint",)))
    with pytest.raises(InputError, match="matches no parameter"):
        identify(g, m, IdentifyOptions(extension=("ujoint",), fixed=("encoder.lower_axis",)))


def daq(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "daq.cli", *args], capture_output=True, text=True, timeout=300
    )


def test_cli_model_extension(tmp_path: Path) -> None:
    run = tmp_path / "synth.h5"
    r = daq("synth", str(run), "--model", str(EXAMPLE), "--postures", "80", "--seed", "3")
    assert r.returncode == 0, r.stderr
    out = tmp_path / "id.json"
    r = daq(
        "identify",
        str(run),
        "--model-extension",
        "lvdt,ujoint",
        "--fix",
        "lvdt.cubic",
        "--holdout",
        "0.25",
        "--json",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    assert "Model extension (ujoint, lvdt)" in r.stdout
    doc = json.loads(out.read_text())
    ext = doc["model_extension"]
    assert ext["groups"] == ["ujoint", "lvdt"]
    assert set(ext["parameters"]) == {"ujoint.upper", "ujoint.lower", "lvdt.scale", "lvdt.cubic"}
    assert ext["parameters"]["lvdt.cubic"]["free"] is False
    assert ext["parameters"]["lvdt.cubic"]["std"] is None
    assert ext["parameters"]["ujoint.lower"]["unit"] == "m"
    assert len(doc["parameters"]) == 56  # the paper's table keeps its shape
    # the simulated rig of the paper's model: the extension finds nothing beyond noise
    for p in ext["parameters"].values():
        if p["free"]:
            assert abs(p["identified"]) < 5 * p["std"]
    assert doc["holdout_rms_after"]["x"] < 30e-6
    bad = daq("identify", str(run), "--model-extension", "ujoint,sag")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "sag" in bad.stderr
    bad = daq("identify", str(run), "--model-extension", "ujoint", "--method", "ik-residual")
    assert bad.returncode == 2 and "needs --method fk" in bad.stderr


def paper_truth(g, fx) -> np.ndarray:
    """The simulator's device effects in this model's parameters: exact for the U joints, the
    encoder and the misalignment; to first order for the cross-axis terms (their antisymmetric
    half is a turn about the link's axis) and for the LVDT's S-shaped error (least squares over
    its range)."""
    u, r = fx.u_joint_offsets, fx.inclinometer_misalignment.rotation
    c = fx.inclinometer_cross_axis
    ca, cb = c.alpha_from_beta, c.beta_from_alpha
    R = g.lvdt_range
    k = 1.5 * np.sqrt(3.0) * fx.lvdt_nonlinearity.fraction
    x = np.linspace(-R, R, 2001)
    m = x + k * (x**3 / R**2 - x)  # the reading of displacement x
    s, cubic = np.linalg.lstsq(np.column_stack([m, m**3 / R**2]), x - m, rcond=None)[0]
    return qvec(
        ujoint__upper=u.upper,
        ujoint__lower=u.lower,
        encoder__lower_axis=fx.encoder_coupling.lower_axis,
        incl__misalign_x=r[0],
        incl__misalign_y=r[1],
        incl__misalign_z=r[2] + (ca - cb) / 2,
        incl__cross_axis=(ca + cb) / 2,
        lvdt__scale=s,
        lvdt__cubic=cubic,
    )


def test_model_is_the_simulated_device(rig) -> None:
    """The readings of the simulator's device chain are this model's, to rounding."""
    from sim_devices import effects as fx

    sim = fx.Effects(
        u_joint_offsets=fx.UJointOffsets(upper=0.4e-3, lower=-0.3e-3),
        inclinometer_axes=fx.InclinometerAxes(),
        inclinometer_misalignment=fx.InclinometerMisalignment(rotation=(0.002, -0.001, 0.003)),
        inclinometer_cross_axis=fx.InclinometerCrossAxis(
            alpha_from_beta=0.004, beta_from_alpha=0.004
        ),
        encoder_coupling=fx.EncoderCoupling(lower_axis=1.5),
    )
    truth = true_geometry(rig, ErrorModel(), np.random.default_rng(8))
    x = sample_postures(rig, 40, np.random.default_rng(9))
    theirs = fx.device_signals(truth, x, 0.0, sim)
    q = qvec(
        ujoint__upper=0.4e-3,
        ujoint__lower=-0.3e-3,
        encoder__lower_axis=1.5,
        incl__misalign_x=0.002,
        incl__misalign_y=-0.001,
        incl__misalign_z=0.003,
        incl__cross_axis=0.004,
    )
    mine = extended_readings(truth, q, x, ("ujoint", "encoder", "inclinometer"))
    for a, b in zip(mine, theirs, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_goal_on_the_paper_preset() -> None:
    """errors = "paper" (every effect of the simulator, the ones this model does not have
    included): the extended model's hold-out RMS is at least 5x below the paper model's in every
    component, and every extension parameter's true value lies within 4 sigma."""
    from sim_devices.effects import preset
    from sim_devices.synth import synthesize

    g = RIGS["default"]()
    c = synthesize(g, 250, 1, errors="paper")
    m = c.measurements.subset(np.flatnonzero(c.valid))
    train, hold = split_holdout(len(m), 0.3, 1)
    paper = identify(g, m.subset(train))
    ext = identify(g, m.subset(train), IdentifyOptions(extension=ALL))
    rms_paper = compare(g, paper.identified, m.subset(hold)).after.rms
    rms_ext = extended_compare(g, ext.identified, ext.extension, m.subset(hold)).after.rms
    assert np.all(rms_paper > 5 * rms_ext), (rms_paper, rms_ext)
    x = ext.extension
    z = (x.value - paper_truth(g, preset("paper").effects)) / x.std
    assert np.all(np.abs(z) < 4), dict(zip(EXTENSION_NAMES, z, strict=True))
