"""The fast identification paths (Gauss-Newton for fk, nuisance elimination for ik-residual)
against least_squares (dogbox, the solver they replace) on the same synthetic campaigns, and
their building blocks against the dense formulations they replace."""

from __future__ import annotations

import numpy as np
import pytest

from calib import IdentifyOptions, ParameterSpace, SensorNoise, forward_kinematics, identify
from calib.evaluation import compare
from calib.fk_jacobian import (
    chain_derivatives,
    linear_pose_change,
    pose_derivatives,
    weighted_fk_jacobian,
)
from calib.kinematics import chain_terms, pose_jacobian
from calib.model import (
    POSE4,
    computed_pose_jacobian,
    ik_parameter_jacobian,
    measured_device_jacobian,
    measured_pose_jacobian,
    pose_error_whitening,
    weighted_ik_jacobian,
)
from calib.parameters import match_names
from calib.variable_projection import eliminated_step
from sim_devices import synthesize
from tests.conftest import RIGS

pytestmark = pytest.mark.slow

FIXED = ("chain*.l", "device.gamma")


def _campaign(n: int, seed: int):
    nominal = RIGS["default"]()
    camp = synthesize(nominal, int(1.5 * n), seed)
    return nominal, camp.measurements.subset(np.flatnonzero(camp.valid)[:n])


def _assert_same_result(old, new, nominal, m) -> None:
    """Same estimate (to 1e-3 of a standard deviation), standard deviations, variance factor and
    Table I figures, free mask and identifiability."""
    np.testing.assert_array_equal(new.free, old.free)
    np.testing.assert_array_equal(new.identifiable, old.identifiable)
    f = old.free
    assert np.max(np.abs(new.p_identified - old.p_identified)[f] / old.std[f]) < 1e-3
    np.testing.assert_array_equal(new.p_identified[~f], old.p_identified[~f])
    np.testing.assert_allclose(new.std[f], old.std[f], rtol=1e-6)
    assert new.sigma2 == pytest.approx(old.sigma2, rel=1e-9)
    np.testing.assert_allclose(new.residual_ratio, old.residual_ratio, rtol=1e-6)
    a, b = compare(nominal, old.identified, m), compare(nominal, new.identified, m)
    for field in ("rms", "mean", "ci_low", "ci_high"):
        scale = np.max(np.abs(getattr(a.before, field)))
        np.testing.assert_allclose(
            getattr(b.after, field), getattr(a.after, field), rtol=0, atol=1e-6 * scale
        )


@pytest.mark.parametrize("fixed", [(), FIXED])
@pytest.mark.parametrize("n", [100, 1000])
def test_gauss_newton_fk_matches_least_squares(n: int, fixed: tuple[str, ...]) -> None:
    nominal, m = _campaign(n, 31 + n)
    old = identify(nominal, m, IdentifyOptions(solver="dogbox", fixed=fixed))
    new = identify(nominal, m, IdentifyOptions(fixed=fixed))
    assert new.message.startswith("Gauss-Newton") and new.success
    assert not old.message.startswith("Gauss-Newton")
    _assert_same_result(old, new, nominal, m)


@pytest.mark.parametrize("fixed", [(), FIXED])
@pytest.mark.parametrize("n", [100, 1000])
def test_eliminated_ik_residual_matches_least_squares(n: int, fixed: tuple[str, ...]) -> None:
    nominal, m = _campaign(n, 41 + n)
    old = identify(nominal, m, IdentifyOptions(method="ik-residual", solver="dogbox", fixed=fixed))
    new = identify(nominal, m, IdentifyOptions(method="ik-residual", fixed=fixed))
    assert new.message.startswith("Gauss-Newton") and new.success
    _assert_same_result(old, new, nominal, m)


@pytest.mark.parametrize("loss", ["soft_l1", "huber", "cauchy", "arctan"])
def test_robust_losses_keep_least_squares(loss: str) -> None:
    nominal, m = _campaign(100, 51)
    old = identify(nominal, m, IdentifyOptions(solver="dogbox", loss=loss))
    new = identify(nominal, m, IdentifyOptions(loss=loss))
    assert not new.message.startswith("Gauss-Newton")
    np.testing.assert_array_equal(new.p_identified, old.p_identified)
    np.testing.assert_array_equal(new.std, old.std)
    assert new.cost_history == old.cost_history


@pytest.mark.parametrize("method", ["fk", "ik-residual"])
def test_an_active_bound_falls_back_to_least_squares(method: str) -> None:
    nominal, m = _campaign(100, 61)
    free_run = identify(nominal, m, IdentifyOptions(method=method))
    lower, upper = ParameterSpace(nominal).default_bounds(free_run.p_nominal)
    k = int(np.argmax(np.abs(free_run.p_identified - free_run.p_nominal) / free_run.std))
    # the bound cuts the unconstrained optimum off: the optimum lies on it
    if free_run.p_identified[k] > free_run.p_nominal[k]:
        upper[k] = 0.5 * (free_run.p_nominal[k] + free_run.p_identified[k])
    else:
        lower[k] = 0.5 * (free_run.p_nominal[k] + free_run.p_identified[k])
    opts = {"method": method, "lower": lower, "upper": upper}
    old = identify(nominal, m, IdentifyOptions(solver="dogbox", **opts))
    new = identify(nominal, m, IdentifyOptions(**opts))
    assert not new.message.startswith("Gauss-Newton")
    np.testing.assert_array_equal(new.p_identified, old.p_identified)
    assert new.cost_history == old.cost_history
    assert new.p_identified[k] in (lower[k], upper[k])


def test_fast_fk_jacobian_equals_the_dense_assembly() -> None:
    nominal, m = _campaign(50, 71)
    space = ParameterSpace(nominal)
    p = space.to_vector(nominal)
    poses = forward_kinematics(nominal, m.joints, m.pose_cmd).poses
    dxc_full, jinv_full = computed_pose_jacobian(space, p, nominal, poses)
    W = pose_error_whitening(nominal, m, jinv_full, SensorNoise())
    for fixed in ((), FIXED, ("chain3",)):
        free = ~match_names(fixed)
        de = measured_pose_jacobian(nominal, m) - dxc_full[:, POSE4, :]
        J_old = np.einsum("nij,njk->nik", W, de[:, :, free]).reshape(-1, int(free.sum()))
        jinv, dlam = chain_derivatives(space, p, nominal, poses)
        np.testing.assert_array_equal(pose_derivatives(jinv, dlam, free), dxc_full[:, :, free])
        np.testing.assert_array_equal(jinv, jinv_full)
        J_fused = weighted_fk_jacobian(W, jinv, dlam, measured_device_jacobian(nominal, m), free)
        np.testing.assert_allclose(J_fused, J_old, rtol=0, atol=1e-13 * np.max(np.abs(J_old)))
    # the linear change of the computed poses, without dX_c/dp formed
    dp = np.random.default_rng(3).normal(size=p.size) * 1e-4
    np.testing.assert_allclose(
        linear_pose_change(jinv_full, dlam, dp), dxc_full @ dp, rtol=0, atol=1e-15
    )


def _chain_diagonal(block: np.ndarray) -> np.ndarray:
    """Per-chain derivatives (N, 6, 9) of lambda_c placed into full rows (N, 6, 56)."""
    full = np.zeros((block.shape[0], 6, 56))
    c = np.arange(6)[:, None]
    full[:, c, 9 * c + np.arange(9)[None]] = block
    return full


def test_structured_ik_jacobian_equals_the_dense_product() -> None:
    nominal, m = _campaign(50, 72)
    space = ParameterSpace(nominal)
    p = space.to_vector(nominal)
    poses = forward_kinematics(nominal, m.joints, m.pose_cmd).poses
    t = chain_terms(nominal, poses)
    jx = pose_jacobian(nominal, poses, t)
    block = ik_parameter_jacobian(space, p, nominal, poses, t)
    dxm = measured_pose_jacobian(nominal, m)[:, :3, :]
    W = np.random.default_rng(4).normal(size=(len(m), 6, 6))
    dense = W @ (_chain_diagonal(block) + jx[:, :, :3] @ dxm)
    fast = weighted_ik_jacobian(W, block, jx[:, :, :3], measured_device_jacobian(nominal, m))
    np.testing.assert_allclose(fast, dense, rtol=0, atol=1e-13 * np.max(np.abs(dense)))


def test_eliminated_step_equals_the_dense_least_squares_step() -> None:
    rng = np.random.default_rng(5)
    n, k, nf = 40, 6, 7
    r = rng.normal(size=(n, k))
    jp = rng.normal(size=(n, k, nf))
    jq = rng.normal(size=(n, k, 2))
    dense = np.zeros((n * k, nf + 2 * n))
    dense[:, :nf] = jp.reshape(-1, nf)
    for i in range(n):
        dense[i * k : (i + 1) * k, nf + 2 * i : nf + 2 * i + 2] = jq[i]
    ref = np.linalg.lstsq(dense, -r.ravel(), rcond=None)[0]
    dp, dq, _, predicted = eliminated_step(r, jp, jq)
    np.testing.assert_allclose(dp, ref[:nf], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(dq.ravel(), ref[nf:], rtol=1e-9, atol=1e-12)
    after = r.ravel() + dense @ ref
    assert predicted == pytest.approx(0.5 * (r.ravel() @ r.ravel() - after @ after), rel=1e-9)
