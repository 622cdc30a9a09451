"""The example campaign's plan, judged from outside the sequencer.

- every setpoint recomputed with `calib` alone (forward kinematics of the commanded sliders, the
  device equation, the strokes) is inside the subspace with the margins stated here, while straight
  Cartesian lines between the same postures leave it on some moves;
- on the true rig of the default simulated rig (`sim_devices`, Table-I-like errors, the base 35 mm
  off), the planned postures put the true platform inside the device's range and no setpoint
  drives the true device past its LVDT range or its tilt limit, with and without `adapt`;
- the plan is a deterministic function of the resolved campaign.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from calib import (
    Geometry,
    IdentifyOptions,
    device_readings,
    forward_kinematics,
    identify,
    inverse_kinematics,
)
from calib.rotation import euler_matrix
from daq.campaign import load_campaign
from daq.overrides import parse_override
from sequencer import Plan, compare_plans, make_plan, plan_rest
from sim_devices import ErrorModel, true_geometry
from sim_devices.synth import synthesize_at
from tests.conftest import ROOT

EXAMPLE = ROOT / "examples" / "campaign.toml"

# the margins the example campaign states (examples/campaign.toml, [workspace])
LVDT_MARGIN = 0.001  # m inside the LVDT's half range, for every true pose the model error allows
LATERAL, VERTICAL = 0.040, 0.005  # m: the model error the margins are kept for
TILT_LIMIT = math.radians(20.0)
STROKE_MARGIN = 0.002  # m


@pytest.fixture(scope="module")
def campaign():
    return load_campaign(EXAMPLE)


@pytest.fixture(scope="module")
def plan(campaign) -> Plan:
    return make_plan(campaign.plan_spec(), campaign.nominal)


def _tilts(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    u = poses[:, :3] / np.linalg.norm(poses[:, :3], axis=1)[:, None]
    zp = euler_matrix(poses[:, 3], poses[:, 4], poses[:, 5])[:, :, 2]
    upper = np.arccos(np.clip(u[:, 2], -1, 1))
    lower = np.arccos(np.clip(np.einsum("ni,ni->n", u, zp), -1, 1))
    return upper, lower


def _worst_lvdt(g: Geometry, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """LVDT readings (calib's eq. 3 inverse) at the nominal and at the two extreme true positions
    the model error allows (pushed out along the horizontal and down, and in and up), and the
    widest upper U-joint tilt (pushed out and up)."""
    p = poses[:, :3]
    ph = np.linalg.norm(p[:, :2], axis=1)
    d = np.where(ph[:, None] > 0, p[:, :2] / np.where(ph > 0, ph, 1)[:, None], [1.0, 0.0])
    out = np.column_stack([p[:, :2] + LATERAL * d, p[:, 2] + VERTICAL])
    inward = np.minimum(LATERAL, ph)[:, None] * d
    near = np.column_stack([p[:, :2] - inward, p[:, 2] - VERTICAL])
    wide = np.column_stack([p[:, :2] + LATERAL * d, p[:, 2] - VERTICAL])
    nominal, _, _ = device_readings(g, p)
    far, _, _ = device_readings(g, out)
    close, _, _ = device_readings(g, near)
    tilt = np.arccos(wide[:, 2] / np.linalg.norm(wide, axis=1))
    return nominal, np.maximum(np.abs(far), np.abs(close)), tilt


def _inside_with_margins(g: Geometry, poses: np.ndarray) -> np.ndarray:
    """The subspace the plan keeps, recomputed with calib: worst-case LVDT and upper tilt, the
    lower U joint, the orientation limits and the strokes less their margin."""
    _, worst, tilt = _worst_lvdt(g, poses)
    _, lower = _tilts(poses)
    lam = inverse_kinematics(g, poses)
    turn = np.arcsin(math.hypot(LATERAL, VERTICAL) / np.linalg.norm(poses[:, :3], axis=1))
    ok = worst <= g.lvdt_range - LVDT_MARGIN + 1e-12
    ok &= tilt <= TILT_LIMIT + 1e-12
    ok &= lower + turn + math.radians(1.0) <= TILT_LIMIT + 1e-12
    ok &= np.all(np.abs(poses[:, 3:5]) <= math.radians(6.0) + 1e-12, axis=1)
    ok &= np.abs(poses[:, 5]) <= math.radians(15.0) + 1e-12
    with np.errstate(invalid="ignore"):
        ok &= np.all((lam >= STROKE_MARGIN) & (lam <= 0.30 - STROKE_MARGIN), axis=1)
    return ok


def test_every_setpoint_recomputed_with_calib_is_inside(campaign, plan: Plan) -> None:
    g = campaign.nominal
    mv = plan.moves
    assert len(plan) == 100 and len(mv) == 101 and mv.n_setpoints > 5000
    # where the commanded sliders put the nominal platform: forward kinematics
    fk = forward_kinematics(g, mv.setpoint_sliders, mv.setpoint_poses)
    assert fk.all_converged
    poses = fk.poses
    np.testing.assert_allclose(inverse_kinematics(g, poses), mv.setpoint_sliders, atol=1e-12)
    assert _inside_with_margins(g, poses).all()
    # the margins stated, as the nominal figures they leave
    nominal, worst, tilt = _worst_lvdt(g, poses)
    upper, lower = _tilts(poses)
    assert np.max(np.abs(nominal)) <= 0.0065  # |Lm| <= 6.5 mm of the LVDT's 12.7 mm
    assert np.max(worst) <= 0.0117 + 1e-12  # with 40 mm / 5 mm of model error: 1 mm margin
    assert math.degrees(np.max(upper)) <= 10.0 and math.degrees(np.max(tilt)) <= 20.0
    assert math.degrees(np.max(lower)) <= 15.0
    lam = mv.setpoint_sliders
    assert np.min(lam) >= 0.002 and np.max(lam) <= 0.298
    # the setpoints run at the planned rate and speed
    rate, speed = campaign.spec.motion.setpoint_rate, campaign.spec.motion.slider_speed
    path = np.vstack([inverse_kinematics(g, plan.start[None]), lam])
    assert np.max(np.abs(np.diff(path, axis=0))) * rate <= speed * (1 + 1e-9)
    # every move ends on its posture; the last one home
    ends = mv.setpoint_offsets[1:] - 1
    np.testing.assert_allclose(poses[ends[:-1]], plan.poses, atol=1e-9)
    np.testing.assert_allclose(poses[-1], [0, 0, g.L0, 0, 0, 0], atol=1e-9)


def test_straight_cartesian_lines_would_leave(campaign, plan: Plan) -> None:
    g = campaign.nominal
    path = plan.path
    s = np.linspace(0.0, 1.0, 41)
    a, b = path[:-1], path[1:]
    line = a[:, None, :] + s[None, :, None] * (b - a)[:, None, :]
    ok = _inside_with_margins(g, line.reshape(-1, 6)).reshape(len(a), -1).all(axis=1)
    assert np.sum(~ok) >= 3, np.sum(~ok)
    # while the plan's own path between the same postures stays inside (checked above)


def test_the_plan_is_a_function_of_the_resolved_campaign(campaign, plan: Plan) -> None:
    again = make_plan(campaign.plan_spec(), campaign.nominal)
    assert compare_plans(plan, again) == {"sliders": 0.0, "setpoints": 0.0, "durations": 0.0}
    other = load_campaign(EXAMPLE, [parse_override("postures.seed=2")])
    different = make_plan(other.plan_spec(), other.nominal)
    diff = compare_plans(plan, different)
    assert diff.get("shape") == math.inf or diff["sliders"] > 1e-3


def _truth(campaign) -> Geometry:
    """The simulated rig's true geometry, as `daq.simulated` builds it from the rig's seed."""
    return true_geometry(
        campaign.nominal, ErrorModel(), np.random.default_rng(campaign.rig.spec.sim.seed)
    )


def _true_device(truth: Geometry, sliders: np.ndarray, guess: np.ndarray):
    """What the true rig does at commanded sliders: its pose, LVDT reading and U-joint tilts."""
    fk = forward_kinematics(truth, sliders, guess)
    lvdt = np.linalg.norm(fk.poses[:, :3], axis=1) - truth.L0
    upper, lower = _tilts(fk.poses)
    return fk, lvdt, upper, lower


def _true_figures(truth: Geometry, plans: list[Plan]) -> dict[str, float]:
    n_in = n = 0
    worst_lvdt = worst_tilt = 0.0
    for p in plans:
        fk, lvdt, upper, lower = _true_device(truth, p.sliders, p.poses)
        inside = fk.converged & (np.abs(lvdt) <= truth.lvdt_range)
        inside &= (upper <= TILT_LIMIT) & (lower <= TILT_LIMIT)
        n_in += int(np.sum(inside))
        n += len(p)
        fk, lvdt, upper, lower = _true_device(
            truth, p.moves.setpoint_sliders, p.moves.setpoint_poses
        )
        assert fk.all_converged
        worst_lvdt = max(worst_lvdt, float(np.max(np.abs(lvdt))))
        worst_tilt = max(worst_tilt, float(np.max(np.maximum(upper, lower))))
    return {"inside": n_in / n, "lvdt": worst_lvdt, "tilt": worst_tilt}


@pytest.mark.slow
def test_the_true_platform_lands_inside(campaign, plan: Plan) -> None:
    truth = _truth(campaign)
    # the truth is far from the nominal: the base is 35 mm off
    lam = inverse_kinematics(campaign.nominal, plan.poses)
    off = forward_kinematics(truth, lam, plan.poses).poses[:, :3] - plan.poses[:, :3]
    assert np.max(np.abs(off[:, 1])) > 0.03
    fig = _true_figures(truth, [plan])
    assert fig["inside"] >= 0.95, fig
    assert fig["lvdt"] <= truth.lvdt_range and fig["tilt"] <= TILT_LIMIT, fig


@pytest.mark.slow
def test_adapt_plans_the_rest_on_the_intermediate_identification(campaign) -> None:
    c = load_campaign(EXAMPLE, [parse_override("postures.adapt.enabled=true")])
    spec = c.plan_spec()
    truth = _truth(c)
    first = make_plan(spec, c.nominal)
    assert first.stage == "first" and len(first) == 25 and first.end is None
    camp = synthesize_at(c.nominal, truth, first.poses, seed=5)
    assert camp.valid.all()
    updated = identify(c.nominal, camp.measurements, IdentifyOptions()).identified
    rest = plan_rest(spec, updated, first)
    assert rest.stage == "rest" and len(rest) == 75
    np.testing.assert_allclose(rest.end, [0, 0, updated.L0, 0, 0, 0])
    fig = _true_figures(truth, [first, rest])
    assert fig["inside"] >= 0.95, fig
    assert fig["lvdt"] <= truth.lvdt_range and fig["tilt"] <= TILT_LIMIT, fig
    # the second stage uses the wider subspace the smaller model error leaves
    tilt_first = np.max(_tilts(first.poses)[0])
    tilt_rest = np.max(_tilts(rest.poses)[0])
    assert math.degrees(tilt_rest) > 15.0 > 10.0 > math.degrees(tilt_first)


@pytest.mark.parametrize("rig_name", ["default", "vertical-rails", "short-device-link"])
@pytest.mark.parametrize("strategy", ["random", "grid", "optimal"])
def test_every_strategy_plans_inside_on_every_rig(rig_name: str, strategy: str) -> None:
    from sequencer import PlanSpec, PostureRequest
    from sequencer.design import identifiability, information_blocks
    from tests.conftest import RIGS

    g = RIGS[rig_name]()
    spec = PlanSpec(postures=PostureRequest(strategy=strategy, count=40, candidates=400))
    p = make_plan(spec, g)
    assert len(p) == 40 and p.check.ok.all()
    assert p.moves.setpoint_check.ok.all() and p.moves.waypoint_check.ok.all()
    assert identifiability(information_blocks(g, p.poses)).rank == 56
    # distinct postures, in an order much shorter than the strategy's own
    assert len(np.unique(np.round(p.sliders, 9), axis=0)) == 40
    given = np.vstack([p.start, p.poses[np.argsort(p.source)], p.start])
    lam_given = inverse_kinematics(g, given)
    lam_plan = inverse_kinematics(g, p.path)
    assert (
        np.abs(np.diff(lam_plan, axis=0)).max(axis=1).sum()
        < np.abs(np.diff(lam_given, axis=0)).max(axis=1).sum()
    )
