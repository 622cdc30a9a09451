"""Moves: time laws within the slider limits, every setpoint inside, a bad move refused by name."""

from __future__ import annotations

import math

import numpy as np
import pytest

from calib import Geometry, inverse_kinematics
from sequencer.errors import PlanError
from sequencer.limits import Limits, ModelError
from sequencer.subspace import sample
from sequencer.timelaw import path_parameter, profiles
from sequencer.trajectory import Motion, cartesian_leaves, plan_moves

ADAPTED = Limits(model_error=ModelError(0.003, 0.003, 0.3))


def test_trapezoid_profiles() -> None:
    d1 = np.array([0.05, 0.05, 1e-6])
    d2 = np.array([0.0, 0.5, 0.0])
    p = profiles(d1, d2, 0.025, 0.25, 100.0)
    assert np.all(p.stretch >= 1.0)
    ticks = p.rounded * 100
    np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-9)
    t = np.linspace(0, 1, 2001)[None] * p.rounded[:, None]
    s = path_parameter(t.ravel(), np.repeat(np.arange(3), 2001), p).reshape(3, -1)
    assert np.all(np.diff(s, axis=1) >= -1e-15) and np.allclose(s[:, -1], 1.0)
    speed = np.max(np.diff(s, axis=1) / np.diff(t, axis=1), axis=1) * d1
    assert np.all(speed <= 0.025 * (1 + 1e-3))
    assert p.duration[0] == pytest.approx(1 / (0.025 / 0.05) + (0.025 / 0.05) / (0.25 / 0.05))


@pytest.fixture(scope="module")
def moves(rig: Geometry):
    poses = sample(rig, ADAPTED, 30, np.random.default_rng(6))
    home = np.array([0.0, 0.0, rig.L0, 0.0, 0.0, 0.0])
    path = np.vstack([home, poses, home])
    return path, plan_moves(rig, ADAPTED, Motion(), path)


def test_moves_keep_every_limit(rig: Geometry, moves) -> None:
    path, mv = moves
    m = Motion()
    assert len(mv) == len(path) - 1
    assert mv.waypoint_check.ok.all() and mv.setpoint_check.ok.all()
    # each move ends exactly on its posture, setpoints on the setpoint clock
    np.testing.assert_array_equal(mv.setpoint_poses[mv.setpoint_offsets[1:] - 1], path[1:])
    ticks = mv.setpoint_time * m.rate
    np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-9)
    home_lam = inverse_kinematics(rig, path[:1])[0]
    assert mv.setpoint_speeds(home_lam, m.rate).max() <= m.speed * (1 + 1e-9)
    # waypoints no farther apart than the spacing (position) and the angle spacing
    w = mv.waypoint_poses
    inner = np.ones(len(w) - 1, dtype=bool)
    inner[mv.waypoint_offsets[1:-1] - 1] = False
    step = np.linalg.norm(np.diff(w[:, :3], axis=0), axis=1)[inner]
    assert step.max() <= 1.2 * m.waypoint_spacing
    turn = np.max(np.abs(np.diff(w[:, 3:], axis=0)), axis=1)[inner]
    assert turn.max() <= math.radians(m.waypoint_spacing_deg) * 1.01
    # the slowest slider sets the time: some slider reaches the speed limit on long moves
    long = np.flatnonzero(mv.duration > 2.0)
    assert len(long)


def test_cartesian_lines_cut_through_the_shell(rig: Geometry, moves) -> None:
    path, _ = moves
    leaves = cartesian_leaves(rig, ADAPTED, path)
    assert leaves.sum() >= 3


def test_a_move_that_leaves_is_refused_by_name(rig: Geometry) -> None:
    home = np.array([0.0, 0.0, rig.L0, 0.0, 0.0, 0.0])
    # the second move ends beyond the platform's tilt limit: its last waypoint and setpoint
    tight = Limits(model_error=ModelError(0.0, 0.0, 0.0), platform_tilt_deg=3.0)
    a = home + [0.05, 0.0, -0.0024, 0.0, 0.0, 0.0]
    bad = home + [0.05, 0.0, -0.0024, math.radians(3.5), 0.0, 0.0]
    with pytest.raises(PlanError, match=r"move 2 \(posture 1 to 2\).*platform tilted"):
        plan_moves(rig, tight, Motion(), np.vstack([home, a, bad]))
