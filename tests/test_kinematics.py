"""Inverse and forward kinematics: FK(IK(X)) = X over the workspace, failures reported."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from calib import Geometry, forward_kinematics, hexaslide, inverse_kinematics, pose_jacobian
from calib.kinematics import FkStatus, chain_terms, default_max_distance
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
    assume(np.all(np.isfinite(lam)))  # outside the assembly region there is nothing to invert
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
    assert fk.status[0] == FkStatus.CONVERGED


def _det(g: Geometry, x: np.ndarray) -> float:
    return float(np.linalg.det(pose_jacobian(g, np.atleast_2d(x)))[0])


def _singular_depth() -> float:
    """The depth z at which the level platform lowered under the device meets a parallel
    singularity of the default rig (det dlambda/dX = 0), by bisection: about 0.884 m."""
    lo, hi = DEFAULT.L0, 0.92
    assert _det(DEFAULT, [0, 0, lo, 0, 0, 0]) < 0 < _det(DEFAULT, [0, 0, hi, 0, 0, 0])
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _det(DEFAULT, [0, 0, mid, 0, 0, 0]) < 0 else (lo, mid)
    return lo


def test_fk_across_a_singularity_is_a_branch_jump_not_a_pose() -> None:
    z_s = _singular_depth()
    other = np.array([0.0, 0.0, z_s + 0.01, 0.0, 0.0, 0.0])  # 1 cm past it: the other mode
    lam = inverse_kinematics(DEFAULT, other[None])
    assert np.all(np.isfinite(lam)) and _det(DEFAULT, other) > 0
    # guesses on the workspace's side (det < 0): 3 cm before the singularity, and the reference
    # posture. Newton does reach `other` from both (it solves the equations to 1e-15), but that is
    # the other assembly mode, and it is reported as such, not returned as the pose
    guesses = np.array([[0.0, 0.0, z_s - 0.03, 0.0, 0.0, 0.0], [0.0, 0.0, DEFAULT.L0, 0, 0, 0]])
    assert all(_det(DEFAULT, gs) < 0 for gs in guesses)
    for bound in (None, (np.inf, np.inf)):  # the sign alone catches it, whatever the bound
        fk = forward_kinematics(DEFAULT, np.repeat(lam, 2, axis=0), guesses, max_distance=bound)
        assert list(fk.status) == [FkStatus.BRANCH_JUMP] * 2
        assert not fk.converged.any() and fk.branch_jump.all()
        assert np.all(np.isnan(fk.poses))
        assert np.all(fk.residual < 1e-12)  # it was a solution: only the branch check refused it
    # from the other side of the singularity the same joints give the pose, on its own branch
    fk = forward_kinematics(DEFAULT, lam, other + [0.01, -0.01, 0.01, 0.02, -0.02, 0.02])
    assert fk.status[0] == FkStatus.CONVERGED
    np.testing.assert_allclose(fk.poses[0], other, atol=1e-10)


def test_fk_with_a_chain_on_its_other_branch_is_not_returned() -> None:
    # sliders of a pose with one chain mirrored onto the plus root of eq. (2) (the slider beyond
    # the foot of the perpendicular from B): no pose of the model's branch has them nearby
    x = np.array([[0.02, -0.03, 0.515, 0.03, -0.02, 0.1]])
    t = chain_terms(DEFAULT, x)
    lam = np.repeat(t.lam, 6, axis=0)
    lam[np.arange(6), np.arange(6)] = (t.s + t.q)[0]
    fk = forward_kinematics(DEFAULT, lam, np.repeat(x, 6, axis=0))
    assert not fk.converged.any() and np.all(np.isnan(fk.poses))
    assert np.all(fk.status == FkStatus.NOT_CONVERGED)


def test_fk_beyond_the_distance_bound_is_not_returned() -> None:
    home = np.array([0.0, 0.0, DEFAULT.L0, 0.0, 0.0, 0.0])
    lam = inverse_kinematics(DEFAULT, home[None])
    assert default_max_distance(DEFAULT) == (DEFAULT.L0, 0.6)
    # a guess turned 0.9 rad about z': Newton travels 0.9 rad, further than the bound allows
    guess = home + [0.0, 0.0, 0.0, 0.0, 0.0, 0.9]
    assert _det(DEFAULT, guess) < 0  # same sign: only the bound can refuse it
    fk = forward_kinematics(DEFAULT, lam, guess)
    assert fk.status[0] == FkStatus.TOO_FAR and fk.branch_jump[0]
    assert np.all(np.isnan(fk.poses)) and fk.residual[0] < 1e-12
    fk = forward_kinematics(DEFAULT, lam, guess, max_distance=(np.inf, np.inf))
    assert fk.status[0] == FkStatus.CONVERGED
    # the bound applies to position too
    fk = forward_kinematics(DEFAULT, lam, home + [0.05, 0, 0, 0, 0, 0], max_distance=(0.04, 0.6))
    assert fk.status[0] == FkStatus.TOO_FAR


def test_fk_from_a_far_guess_on_the_same_branch_converges() -> None:
    # the two postures of a sample that lie furthest apart: one is the other's guess
    x = sample_postures(DEFAULT, 400, np.random.default_rng(8))
    d = np.linalg.norm(x[:, None, :3] - x[None, :, :3], axis=2)
    i, j = np.unravel_index(np.argmax(d), d.shape)
    assert d[i, j] > 0.3  # across most of the device's cap (0.36 m wide)
    assert np.sign(_det(DEFAULT, x[i])) == np.sign(_det(DEFAULT, x[j]))
    lam = inverse_kinematics(DEFAULT, x[[i, j]])
    fk = forward_kinematics(DEFAULT, lam, x[[j, i]])
    assert fk.all_converged and list(fk.status) == [FkStatus.CONVERGED] * 2
    np.testing.assert_allclose(fk.poses, x[[i, j]], atol=1e-10)
    # and a cold start from the reference posture reaches every posture of the sample
    fk = forward_kinematics(DEFAULT, inverse_kinematics(DEFAULT, x))
    assert fk.all_converged
    np.testing.assert_allclose(fk.poses, x, atol=1e-10)


def test_unstartable_postures_say_so() -> None:
    x = sample_postures(DEFAULT, 3, np.random.default_rng(9))
    lam = inverse_kinematics(DEFAULT, x)
    guess = x.copy()
    guess[1, 0] = np.nan  # no guess
    guess[2, 2] = -2.0  # a guess where no chain closes
    fk = forward_kinematics(DEFAULT, lam, guess)
    assert list(fk.status) == [FkStatus.CONVERGED, FkStatus.NO_START, FkStatus.NO_START]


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
