"""Identification on synthetic campaigns: convergence, accuracy against the truth, honesty of the
reported uncertainty, agreement of the two methods. Every rig variant gets the same checks."""

from __future__ import annotations

import numpy as np
import pytest

from calib import (
    Geometry,
    IdentifyOptions,
    Measurements,
    ParameterSpace,
    device_readings,
    identify,
    inverse_kinematics,
)
from calib.evaluation import compare, split_holdout
from calib.identification import _FkProblem
from calib.model import computed_pose_jacobian, pose_error_whitening
from calib.statistics import error_statistics
from calib.workspace import sample_postures
from sim_devices import ErrorModel, synthesize, true_geometry
from tests.conftest import RIGS

pytestmark = pytest.mark.slow


def rms(e: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(e**2, axis=0))


def exact_measurements(truth: Geometry, poses: np.ndarray) -> Measurements:
    """Noise-free readings of the true rig at `poses`."""
    L, a, b = device_readings(truth, poses[:, :3])
    return Measurements(inverse_kinematics(truth, poses), L, a, b, poses[:, 5], poses)


@pytest.mark.parametrize("rig_name", list(RIGS))
@pytest.mark.parametrize("method", ["fk", "ik-residual"])
def test_noise_free_data_gives_the_true_parameters(rig_name: str, method: str) -> None:
    nominal = RIGS[rig_name]()
    rng = np.random.default_rng(21)
    truth = true_geometry(nominal, ErrorModel(), rng)
    m = exact_measurements(truth, sample_postures(truth, 60, rng))
    r = identify(nominal, m, IdentifyOptions(method=method))
    assert r.success
    p_true = ParameterSpace(nominal).to_vector(truth)
    np.testing.assert_allclose(r.p_identified, p_true, rtol=0, atol=1e-9)
    assert r.cost_history[-1] < 1e-12 * r.cost_history[0]


@pytest.mark.parametrize("rig_name", list(RIGS))
@pytest.mark.parametrize("seed", [1, 2])
def test_campaign_of_100_postures(rig_name: str, seed: int) -> None:
    nominal = RIGS[rig_name]()
    camp = synthesize(nominal, 100, seed)
    m = camp.measurements.subset(camp.valid)
    r = identify(nominal, m)
    assert r.success and r.n_used == len(m)
    truth_errors = compare(camp.truth, r.identified, m)
    before, after = truth_errors.before, truth_errors.after  # "before" = the true parameters
    # training RMS within 1.15x of what the true parameters give on the same data, per component
    assert np.all(after.rms <= 1.15 * before.rms), after.rms / before.rms
    # the nominal was tens of millimetres off (Table I); calibration removes it
    nominal_rms = compare(nominal, r.identified, m).before.rms
    assert nominal_rms[1] > 0.02 and after.rms[1] < 2e-5
    # the reported standard deviations are honest: >= 95 % of true errors within 4 sigma
    p_true = ParameterSpace(nominal).to_vector(camp.truth)
    z = (r.p_identified - p_true) / r.std
    assert np.mean(np.abs(z) < 4.0) >= 0.95, np.sort(np.abs(z))[-5:]
    assert r.identifiability.rank == 56 and np.isfinite(r.identifiability.condition_number)
    assert r.identifiability.observability_o1 > 0


# Calibration of the reported standard deviations: the fractions of true parameter errors within
# 1, 2 and 4 reported sigmas, pooled over campaigns (the errors of one campaign's 56 parameters
# are correlated, so one campaign alone scatters too much: 0.43 to 0.93 within 1 sigma). For
# normal errors they are 0.683, 0.954 and 0.99994; these campaigns give 0.713, 0.958, 0.999. The
# bounds fail sigmas off by 1.5x either way: sigmas halved give 0.41 and 0.71 within 1 and 2
# sigma, doubled 0.96 and 0.999, off by 1.5x 0.52 and 0.84, or 0.89 and 0.996.
SIGMA_BANDS = {1.0: (0.58, 0.80), 2.0: (0.90, 0.99), 4.0: (0.99, 1.0)}


def sigma_fractions(z: np.ndarray) -> dict[float, float]:
    """Fraction of |z| below each band's number of sigmas."""
    return {k: float(np.mean(np.abs(z) < k)) for k in SIGMA_BANDS}


def calibration_failures(z: np.ndarray) -> list[str]:
    """The bands whose fraction of |z| lies outside its bounds (empty: calibrated)."""
    return [
        f"{f:.3f} within {k:g} sigma, expected {lo} to {hi}"
        for (k, (lo, hi)), f in zip(SIGMA_BANDS.items(), sigma_fractions(z).values(), strict=True)
        if not lo <= f <= hi
    ]


@pytest.fixture(scope="module")
def pooled_z() -> np.ndarray:
    """(identified - true) / std of every parameter of 36 campaigns: 3 rigs, 12 seeds each."""
    zs = []
    for rig_name, make in RIGS.items():
        nominal = make()
        for seed in range(1, 13):
            camp = synthesize(nominal, 100, seed)
            r = identify(nominal, camp.measurements.subset(camp.valid))
            assert r.identifiable.all(), (rig_name, seed)
            p_true = ParameterSpace(nominal).to_vector(camp.truth)
            zs.append((r.p_identified - p_true) / r.std)
    return np.concatenate(zs)


def test_standard_deviations_are_calibrated_at_1_2_and_4_sigma(pooled_z: np.ndarray) -> None:
    assert pooled_z.size == 36 * 56 and np.all(np.isfinite(pooled_z))
    assert not calibration_failures(pooled_z), sigma_fractions(pooled_z)


@pytest.mark.parametrize("factor", [0.5, 2.0, 1 / 1.5, 1.5])
def test_calibration_check_fails_for_wrong_sigmas(pooled_z: np.ndarray, factor: float) -> None:
    # reported sigmas scaled by `factor`: z scales by 1 / factor, and the check must see it
    assert calibration_failures(pooled_z / factor), sigma_fractions(pooled_z / factor)


@pytest.mark.parametrize("rig_name", list(RIGS))
def test_holdout_of_a_larger_campaign(rig_name: str) -> None:
    nominal = RIGS[rig_name]()
    camp = synthesize(nominal, 300, 7)
    m = camp.measurements.subset(camp.valid)
    train, hold = split_holdout(len(m), 0.3, seed=7)
    r = identify(nominal, m.subset(train))
    c = compare(camp.truth, r.identified, m.subset(hold))
    assert c.n_failed == 0 and len(hold) > 60
    assert np.all(c.after.rms <= 1.3 * c.before.rms), c.after.rms / c.before.rms
    c_train = compare(camp.truth, r.identified, m.subset(train))
    assert np.all(c_train.after.rms <= 1.15 * c_train.before.rms)


@pytest.mark.parametrize("rig_name", list(RIGS))
def test_both_methods_reach_the_same_optimum(rig_name: str) -> None:
    nominal = RIGS[rig_name]()
    camp = synthesize(nominal, 100, 3)
    m = camp.measurements.subset(camp.valid)
    a = identify(nominal, m, IdentifyOptions(method="fk"))
    b = identify(nominal, m, IdentifyOptions(method="ik-residual"))
    assert a.success and b.success
    # on noisy data the two costs weight the same noise in different spaces: the optima agree to a
    # small fraction of the parameters' own uncertainty
    assert np.max(np.abs(a.p_identified - b.p_identified) / a.std) < 0.5
    np.testing.assert_allclose(b.std, a.std, rtol=0.15)
    ra, rb = (
        compare(nominal, a.identified, m).after.rms,
        compare(nominal, b.identified, m).after.rms,
    )
    np.testing.assert_allclose(ra, rb, rtol=0.02)


def test_cost_history_starts_at_the_nominal_and_decreases() -> None:
    nominal = RIGS["default"]()
    camp = synthesize(nominal, 100, 4)
    m = camp.measurements.subset(camp.valid)
    r = identify(nominal, m)
    h = np.array(r.cost_history)
    assert len(h) >= 3 and np.all(np.diff(h) <= 1e-9 * h[0])
    assert h[0] > 1e4 * h[-1]  # the sharp initial decrease of the paper's Fig. 4


def test_fixed_parameters_stay_nominal() -> None:
    nominal = RIGS["default"]()
    camp = synthesize(nominal, 100, 5)
    m = camp.measurements.subset(camp.valid)
    r = identify(nominal, m, IdentifyOptions(fixed=("chain*.l", "device.gamma")))
    fixed = [i for i, n in enumerate(r.names) if n.endswith(".l") or n == "device.gamma"]
    assert len(fixed) == 7 and not r.free[fixed].any()
    np.testing.assert_array_equal(r.p_identified[fixed], r.p_nominal[fixed])
    assert np.all(np.isnan(r.std[fixed])) and np.all(np.isfinite(np.delete(r.std, fixed)))
    assert r.identifiability.n_free == 49


def test_bad_rows_are_left_out_and_counted() -> None:
    nominal = RIGS["default"]()
    camp = synthesize(nominal, 100, 6)
    m = camp.measurements.subset(camp.valid)
    joints = m.joints.copy()
    joints[0, 2] = np.nan  # a lost reading
    joints[1] += 2.0  # sliders where no assembly exists
    lvdt = m.lvdt.copy()
    lvdt[2] = np.inf
    bad = Measurements(joints, lvdt, m.alpha, m.beta, m.phi, m.pose_cmd)
    for method in ("fk", "ik-residual"):
        r = identify(nominal, bad, IdentifyOptions(method=method))
        assert r.n_nonfinite == 2 and r.n_used == len(m) - 3 and r.n_unassemblable == 1
        assert 0 not in r.used_rows and 1 not in r.used_rows and 2 not in r.used_rows


def test_unassemblable_trial_step_is_rejected_not_raised() -> None:
    nominal = RIGS["default"]()
    camp = synthesize(nominal, 40, 8)
    m = camp.measurements.subset(camp.valid)
    space = ParameterSpace(nominal)
    p0 = space.to_vector(nominal)
    free = np.ones(56, bool)
    fk0_poses = m.pose_cmd
    from calib import forward_kinematics

    fk0 = forward_kinematics(nominal, m.joints, fk0_poses)
    _, jinv = computed_pose_jacobian(space, p0, nominal, fk0.poses)
    from calib import SensorNoise

    W = pose_error_whitening(nominal, m, jinv, SensorNoise())
    prob = _FkProblem(space, m, p0, free, fk0.poses, W, SensorNoise())
    x = p0.copy()
    x[8] -= 0.3  # chain 1's link 30 cm shorter: no posture closes
    r = prob.fun(x)
    assert r.shape == (4 * len(m),) and not np.any(np.isfinite(r))
    assert np.all(np.isfinite(prob.fun(p0)))  # and the problem is still usable afterwards


def test_robust_loss_resists_outliers() -> None:
    nominal = RIGS["default"]()
    camp = synthesize(nominal, 100, 9)
    m = camp.measurements.subset(camp.valid)
    phi = m.phi.copy()
    phi[[3, 17, 40]] += 0.02  # three postures with a slipped encoder
    lvdt = m.lvdt.copy()
    lvdt[[5, 22]] += 0.001  # two garbled LVDT readings
    bad = Measurements(m.joints, lvdt, m.alpha, m.beta, phi, m.pose_cmd)
    p_true = ParameterSpace(nominal).to_vector(camp.truth)
    plain = identify(nominal, bad)
    robust = identify(nominal, bad, IdentifyOptions(loss="soft_l1"))
    err_plain = np.abs(plain.p_identified - p_true) / plain.std
    err_robust = np.abs(robust.p_identified - p_true) / robust.std
    assert np.median(err_robust) < 0.5 * np.median(err_plain)


def test_error_statistics_follow_eq5() -> None:
    from scipy import stats

    e = np.random.default_rng(1).normal([1e-3, -2e-3, 0.0, 1e-4], [1e-3, 2e-3, 5e-4, 1e-4], (50, 4))
    s = error_statistics(e)
    half = stats.t.ppf(0.975, 49) * e.std(axis=0, ddof=1) / np.sqrt(50)
    np.testing.assert_allclose(s.ci_low, e.mean(0) - half)
    np.testing.assert_allclose(s.ci_high, e.mean(0) + half)
    np.testing.assert_allclose(s.rms, np.sqrt(np.mean(e**2, 0)))


def test_too_few_postures_is_an_error() -> None:
    from calib import IdentificationError

    nominal = RIGS["default"]()
    camp = synthesize(nominal, 14, 10)
    with pytest.raises(IdentificationError, match="postures are needed"):
        identify(nominal, camp.measurements.subset(camp.valid))
