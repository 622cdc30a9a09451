"""Every analytic Jacobian against central differences."""

from __future__ import annotations

import numpy as np
import pytest

from calib import (
    SensorNoise,
    device_position,
    device_readings,
    forward_kinematics,
    inverse_kinematics,
    pose_jacobian,
)
from calib.device import device_position_jacobian, link_direction
from calib.identification import _FkProblem, _IkProblem
from calib.kinematics import chain_terms
from calib.measurements import Measurements
from calib.model import (
    computed_pose_jacobian,
    ik_parameter_jacobian,
    ik_residual_components,
    measured_pose_jacobian,
    pose_error_whitening,
    whitening,
)
from calib.parameters import ParameterSpace
from calib.workspace import sample_postures
from tests.conftest import RIGS


def central(f, x: np.ndarray, h: float) -> np.ndarray:
    """Central differences of f (returns an array) along each coordinate of x: (..., len(x))."""
    cols = []
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.fixture(params=list(RIGS), ids=list(RIGS))
def setup(request):
    g = RIGS[request.param]()
    rng = np.random.default_rng(11)
    x = sample_postures(g, 20, rng)
    space = ParameterSpace(g)
    p = space.to_vector(g) + rng.normal(0, 1e-3, 56)  # away from the chart origin
    return g, x, space, p


def test_pose_jacobian(setup) -> None:
    g, x, _, _ = setup
    J = pose_jacobian(g, x)
    for i in range(len(x)):
        num = central(lambda xi: inverse_kinematics(g, xi[None])[0], x[i], 1e-6)
        np.testing.assert_allclose(J[i], num, rtol=1e-6, atol=1e-8)


def test_ik_parameter_jacobian(setup) -> None:
    _, x, space, p = setup
    gp = space.to_geometry(p)
    block = ik_parameter_jacobian(space, p, gp, x, chain_terms(gp, x))  # (N, 6, 9)
    num = central(lambda q: inverse_kinematics(space.to_geometry(q), x), p, 1e-6)  # (N, 6, 56)
    for c in range(6):
        np.testing.assert_allclose(block[:, c], num[:, c, 9 * c : 9 * c + 9], rtol=1e-6, atol=1e-8)
        others = np.delete(num[:, c], np.s_[9 * c : 9 * c + 9], axis=1)
        assert np.max(np.abs(others)) < 1e-8


def test_fk_parameter_jacobian_by_implicit_function_theorem(setup) -> None:
    _, x, space, p = setup
    gp = space.to_geometry(p)
    lam = inverse_kinematics(gp, x)
    analytic, _ = computed_pose_jacobian(space, p, gp, x)

    def fk(q):
        r = forward_kinematics(space.to_geometry(q), lam, x)
        assert r.all_converged
        return r.poses

    np.testing.assert_allclose(analytic, central(fk, p, 1e-6), rtol=1e-5, atol=1e-7)


def test_device_equation_derivatives(setup) -> None:
    g, x, space, p = setup
    L, a, b = device_readings(g, x[:, :3])
    np.testing.assert_allclose(device_position(g, L, a, b), x[:, :3], atol=1e-14)
    J = device_position_jacobian(g, L, a, b)
    for name, arr, h in (("d_lvdt", L, 1e-6), ("d_alpha", a, 1e-6), ("d_beta", b, 1e-6)):

        def f(v, name=name):
            args = {"d_lvdt": (v, a, b), "d_alpha": (L, v, b), "d_beta": (L, a, v)}[name]
            return device_position(g, *args)

        num = np.stack(
            [(f(arr + h * e) - f(arr - h * e))[i] / (2 * h) for i, e in enumerate(np.eye(len(arr)))]
        )
        np.testing.assert_allclose(getattr(J, name), num, rtol=1e-6, atol=1e-9)
    m = Measurements(inverse_kinematics(g, x), L, a, b, x[:, 5], x)
    num = central(lambda q: device_position(space.to_geometry(q), L, a, b), p, 1e-6)
    np.testing.assert_allclose(
        measured_pose_jacobian(space.to_geometry(p), m)[:, :3], num, atol=1e-8
    )


def test_device_equation_for_other_gamma() -> None:
    g = RIGS["default"]().replace(gamma=np.radians(84.0))
    x = sample_postures(g, 50, np.random.default_rng(2))
    L, a, b = device_readings(g, x[:, :3])
    np.testing.assert_allclose(device_position(g, L, a, b), x[:, :3], atol=1e-14)
    np.testing.assert_allclose(
        np.linalg.norm(link_direction(a, b, g.gamma), axis=1), 1.0, atol=1e-15
    )


def test_rail_direction_chart_derivative(setup) -> None:
    _, _, space, p = setup
    _, da = space.rail_direction(p)
    for c in range(6):
        idx = [9 * c + 6, 9 * c + 7]

        def f(uv, c=c, idx=idx):
            q = p.copy()
            q[idx] = uv
            return space.rail_direction(q)[0][c]

        np.testing.assert_allclose(da[c], central(f, p[idx], 1e-6), atol=1e-9)


def _measurements(g, x):
    L, a, b = device_readings(g, x[:, :3])
    return Measurements(inverse_kinematics(g, x), L, a, b, x[:, 5], x)


def test_identification_jacobian_fk_method(setup) -> None:
    g, x, space, p = setup
    m = _measurements(space.to_geometry(p), x)  # data of a rig that differs from the reference
    p0 = space.to_vector(g)
    free = np.ones(56, bool)
    free[[3, 20]] = False
    fk0 = forward_kinematics(g, m.joints, x)
    _, jinv = computed_pose_jacobian(space, p0, g, fk0.poses)
    W = pose_error_whitening(g, m, jinv, SensorNoise())
    prob = _FkProblem(space, m, p0, free, fk0.poses, W, SensorNoise())
    x0 = p0[free] + np.random.default_rng(1).normal(0, 2e-4, free.sum())
    J = prob.jac(x0)
    num = central(prob.fun, x0, 1e-7)
    np.testing.assert_allclose(J, num, rtol=1e-5, atol=1e-5 * np.abs(J).max())


def test_identification_jacobian_ik_residual_method(setup) -> None:
    g, x, space, p = setup
    m = _measurements(space.to_geometry(p), x)
    p0 = space.to_vector(g)
    free = np.ones(56, bool)
    W = whitening(ik_residual_components(g, m, x, SensorNoise()).sum(axis=0))
    for dense in (True, False):
        prob = _IkProblem(space, m, p0, free, W, dense, SensorNoise())
        z = np.concatenate([p0, x[:, 3] + 1e-3, x[:, 4] - 1e-3])
        J = prob.jac(z)
        J = J if dense else J.toarray()
        num = central(prob.fun, z, 1e-7)
        np.testing.assert_allclose(J, num, rtol=1e-5, atol=1e-5 * np.abs(J).max())
