"""Inverse and forward kinematics: FK(IK(X)) = X over the workspace, failures reported."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from calib import Geometry, forward_kinematics, hexaslide, inverse_kinematics
from calib.rotation import euler_angles, euler_matrix
from calib.workspace import Workspace, inside, sample_postures
from tests.conftest import RIGS

DEFAULT = hexaslide()
WS = Workspace()


def _pose(
    direction_tilt: float, azimuth: float, radius: float, angles: tuple[float, float, float]
) -> np.ndarray:
    pos = radius * np.array(
        [
            math.sin(direction_tilt) * math.cos(azimuth),
            math.sin(direction_tilt) * math.sin(azimuth),
            math.cos(direction_tilt),
        ]
    )
    return np.concatenate([pos, angles])


poses = st.builds(
    _pose,
    st.floats(0.0, math.radians(WS.tilt_limit_deg)),
    st.floats(-math.pi, math.pi),
    st.floats(DEFAULT.L0 - 0.0107, DEFAULT.L0 + 0.0107),
    st.tuples(
        st.floats(-math.radians(6), math.radians(6)),
        st.floats(-math.radians(6), math.radians(6)),
        st.floats(-math.radians(15), math.radians(15)),
    ),
)


@settings(max_examples=300, deadline=None)
@given(poses)
def test_fk_of_ik_is_identity_over_the_workspace(x: np.ndarray) -> None:
    lam = inverse_kinematics(DEFAULT, x[None])
    if not np.all(np.isfinite(lam)):
        return  # outside the assembly region: nothing to invert
    fk = forward_kinematics(DEFAULT, lam)  # cold start from the reference posture
    assert fk.converged[0]
    np.testing.assert_allclose(fk.poses[0], x, rtol=0, atol=1e-10)


def test_fk_of_ik_vectorised_on_every_rig() -> None:
    for make in RIGS.values():
        g: Geometry = make()
        x = sample_postures(g, 2000, np.random.default_rng(3))
        fk = forward_kinematics(g, inverse_kinematics(g, x))
        assert fk.all_converged
        assert np.max(np.abs(fk.poses - x)) < 1e-10
        assert fk.iterations.max() <= 20  # cold start from the reference posture, step-limited


def test_unreachable_joints_are_reported_not_returned() -> None:
    x = sample_postures(DEFAULT, 10, np.random.default_rng(4))
    lam = inverse_kinematics(DEFAULT, x)
    lam[3] += 0.8  # a slider 0.8 m further than any closure allows
    lam[7, 2] = np.nan
    fk = forward_kinematics(DEFAULT, lam, x)
    assert list(np.flatnonzero(~fk.converged)) == [3, 7]
    assert np.all(np.isnan(fk.poses[[3, 7]]))
    assert np.all(np.isfinite(fk.poses[fk.converged]))
    assert np.all(fk.residual[fk.converged] < 1e-12)


def test_fk_stays_on_the_branch_of_its_guess() -> None:
    # far from the reference posture, started from a nearby guess, Newton lands on that pose
    x = np.array([[0.15, -0.1, 0.49, 0.05, -0.08, 0.2]])
    lam = inverse_kinematics(DEFAULT, x)
    assert np.all(np.isfinite(lam))
    fk = forward_kinematics(DEFAULT, lam, x + [0.01, 0.01, -0.01, 0.02, 0.02, -0.02])
    np.testing.assert_allclose(fk.poses, x, atol=1e-10)


def test_ik_is_the_minus_branch_of_eq2() -> None:
    x = sample_postures(DEFAULT, 50, np.random.default_rng(5))
    lam = inverse_kinematics(DEFAULT, x)
    r = euler_matrix(x[:, 3], x[:, 4], x[:, 5])
    b = x[:, None, :3] + np.einsum("nij,cj->nci", r, DEFAULT.B)
    c = DEFAULT.A0[None] + lam[..., None] * DEFAULT.a[None]
    np.testing.assert_allclose(
        np.linalg.norm(b - c, axis=2), np.broadcast_to(DEFAULT.l, (50, 6)), atol=1e-12
    )
    # the other root lies further along the rail
    d = b - DEFAULT.A0[None]
    s = np.einsum("ci,nci->nc", DEFAULT.a, d)
    assert np.all(lam < s)


def test_euler_angles_round_trip() -> None:
    a = np.random.default_rng(6).uniform(-1.2, 1.2, (100, 3))
    np.testing.assert_allclose(euler_angles(euler_matrix(a[:, 0], a[:, 1], a[:, 2])), a, atol=1e-12)


def test_workspace_sampling_stays_inside() -> None:
    for make in RIGS.values():
        g = make()
        x = sample_postures(g, 500, np.random.default_rng(7))
        assert inside(g, x).all()
        r = np.linalg.norm(x[:, :3], axis=1) - g.L0
        assert np.all(np.abs(r) <= g.lvdt_range - WS.lvdt_margin)
        lam = inverse_kinematics(g, x)
        assert np.all((lam >= g.stroke[:, 0]) & (lam <= g.stroke[:, 1]))
    far = np.array([[0.0, 0.0, DEFAULT.L0 + 0.02, 0.0, 0.0, 0.0]])
    assert not inside(DEFAULT, far)[0]
