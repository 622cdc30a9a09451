"""The simulated rig's device-side and non-geometric effects (`sim_devices.effects`): each one on
alone shows its signature in what the sensors measure; none of them acts in "table1", which
stays what it was; the rig file's `[sim.effects]` keys reach what they configure; the real-time
rig computes its readings with the same functions as the synthetic campaign."""

from __future__ import annotations

import dataclasses
import math

import can
import numpy as np
import pytest

from calib import device_readings, hexaslide, inverse_kinematics
from calib.device import link_direction
from calib.rotation import euler_matrix, rot_x, rot_y, rot_z
from daq.rigfile import SimSpec
from drivers.clock import ScaledClock
from drivers.dbc import load_database
from sim_devices import ErrorModel, device_chain, effects, synthesize, true_geometry
from sim_devices.effects import EFFECTS, Effects, device_signals, from_table, preset
from sim_devices.rig import SimConfig, SimRig

NOMINAL = hexaslide()
TRUTH = true_geometry(NOMINAL, ErrorModel(), np.random.default_rng(1))


def poses(alpha, beta, *, psi=0.0, theta=0.0, phi=0.0, lvdt=0.0, g=NOMINAL) -> np.ndarray:
    """Platform poses (N, 6) whose point P lies where eq. (3) puts it for these pin angles."""
    alpha, beta = np.atleast_1d(np.asarray(alpha, float)), np.atleast_1d(np.asarray(beta, float))
    alpha, beta = np.broadcast_arrays(alpha, beta)
    p = (g.L0 + lvdt) * link_direction(alpha, beta, g.gamma)
    n = len(alpha)
    ang = [np.broadcast_to(np.asarray(v, float), (n,)) for v in (psi, theta, phi)]
    return np.column_stack([p, *ang])


def only(name: str, **settings) -> Effects:
    fx = Effects.paper().only(name)
    if settings:
        fx = dataclasses.replace(fx, **{name: dataclasses.replace(getattr(fx, name), **settings)})
    return fx


# -- presets and the unchanged table1 ------------------------------------------------------------


def test_table1_is_unchanged_and_has_no_effect() -> None:
    """errors="table1" (by name), ErrorModel() and the default give the same campaign, bit for
    bit, and no effect acts in it; with no device effect the device's signals are eq. (3)'s
    inverse and the Euler phi exactly."""
    a, b, c = (
        synthesize(NOMINAL, 30, 4),
        synthesize(NOMINAL, 30, 4, errors="table1"),
        synthesize(NOMINAL, 30, 4, errors=ErrorModel()),
    )
    for other in (b, c):
        for f in ("joints", "lvdt", "alpha", "beta", "phi"):
            x, y = getattr(a.measurements, f), getattr(other.measurements, f)
            assert np.array_equal(x, y, equal_nan=True), f
    assert not preset("table1").effects.active and not preset("none").effects.active
    p = poses([0.1, -0.2], [0.15, 0.05], psi=0.05, phi=0.3)
    sig = device_signals(TRUTH, p, 0.0, Effects(slider_backlash=effects.SliderBacklash()))
    L, al, be = device_readings(TRUTH, p[:, :3])
    assert np.array_equal(sig.lvdt, L) and np.array_equal(sig.alpha, al)
    assert np.array_equal(sig.beta, be) and np.array_equal(sig.phi, p[:, 5])


def test_presets_and_their_effects_by_name() -> None:
    """The paper preset has every effect of EFFECTS and table1's geometric errors; one effect can
    be switched off (or on alone) by name, for a study that removes each in turn."""
    paper = preset("paper")
    assert paper.effects.names == EFFECTS and paper.errors == ErrorModel()
    for name in EFFECTS:
        assert name not in preset("paper", disable=[name]).effects.names
        assert preset("paper", only=[name]).effects.names == (name,)
    with pytest.raises(ValueError, match="unknown effect 'sag'"):
        preset("paper", disable=["sag"])
    with pytest.raises(ValueError, match="unknown error preset 'real'"):
        preset("real")
    camp = synthesize(NOMINAL, 20, 3, errors="paper")
    plain = synthesize(NOMINAL, 20, 3, errors="table1")
    assert np.array_equal(camp.pose_cmd, plain.pose_cmd)  # the same plan, the same true rig
    assert camp.truth.dumps() == plain.truth.dumps()
    assert not np.allclose(camp.measurements.phi, plain.measurements.phi, atol=1e-4)


# -- each effect alone ---------------------------------------------------------------------------


@pytest.mark.parametrize("lower_axis", [0.0, math.pi / 2, 0.3])
def test_u_joint_offsets_follow_the_documented_chain(lower_axis: float) -> None:
    """Pins that do not meet: rebuilding P from the solved joints with the documented chain
    (pin 1 along n through O, pin 2 d_upper further along F1 z, the link, pin 3 along the link's
    y turned by k, pin 4 d_lower further along F3 z) gives the pose back, and the encoder
    housing's z is z'; the LVDT then reads the distance between pins 2 and 3, which differs from
    |OP| - L0 by d_upper cos(q_alpha) + d_lower cos(p1): the offsets' signature grows with the
    pin angles."""
    du, dl = 0.4e-3, 0.3e-3
    p = poses(np.linspace(-0.3, 0.3, 7), np.linspace(0.25, -0.25, 7), psi=0.08, theta=-0.05)
    j = device_chain.solve_joints(NOMINAL, p, du, dl, lower_axis)
    f1 = device_chain.axis_rotation(device_chain.pin1_axis(NOMINAL.gamma), j.q_beta)
    turn = rot_z(np.array(lower_axis))
    f3 = j.link @ turn @ rot_y(j.p1)
    rebuilt = du * f1[..., 2] + j.stroke[:, None] * j.link[..., 2] + dl * f3[..., 2]
    np.testing.assert_allclose(rebuilt, p[:, :3], rtol=0, atol=1e-12)
    zp = euler_matrix(p[:, 3], p[:, 4], p[:, 5])[..., 2]
    np.testing.assert_allclose(j.housing[..., 2], zp, rtol=0, atol=1e-12)
    np.testing.assert_allclose(f3 @ rot_x(j.p2) @ turn.T, j.housing, rtol=0, atol=1e-15)
    home = device_chain.solve_joints(NOMINAL, poses(0.0, 0.0), du, dl, lower_axis)
    np.testing.assert_allclose(home.housing[0], np.eye(3), atol=1e-15)
    fx = only("u_joint_offsets", upper=du, lower=dl)
    if lower_axis:
        fx = dataclasses.replace(fx, encoder_coupling=effects.EncoderCoupling(lower_axis))
    sig = device_signals(NOMINAL, p, 0.0, fx)
    gap = np.linalg.norm(p[:, :3], axis=1) - NOMINAL.L0 - sig.lvdt
    np.testing.assert_allclose(gap, du * np.cos(j.q_alpha) + dl * np.cos(j.p1), atol=2e-6)
    assert np.ptp(gap) > 0.03 * (du + dl)


def test_inclinometer_axes_read_gravity_not_pin_angles() -> None:
    """What the inclinometer really measures: the beta axis reads pin 1's angle exactly, the
    alpha axis reads asin(sin q_alpha cos q_beta) - the pin angle only while q_beta = 0, short by
    about q_alpha q_beta^2 / 2 otherwise (gamma = 90 deg here; with gamma off 90 deg the beta axis
    also senses cos(gamma) sin(q_alpha))."""
    a = np.array([0.2, 0.2, 0.2, -0.15, 0.1])
    b = np.array([0.0, 0.1, 0.3, 0.3, -0.2])
    sig = device_signals(NOMINAL, poses(a, b), 0.0, only("inclinometer_axes"))
    np.testing.assert_allclose(sig.beta, b, atol=1e-12)
    np.testing.assert_allclose(sig.alpha, np.arcsin(np.sin(a) * np.cos(b)), atol=1e-12)
    err = sig.alpha - a
    assert abs(err[0]) < 1e-12 and abs(err[2]) > abs(err[1]) > 0
    np.testing.assert_allclose(err, -a * b**2 / 2, rtol=0.05, atol=1e-12)


def test_inclinometer_misalignment_mixes_the_axes() -> None:
    """The sensor turned by eps about the link's axis: the alpha axis reads about eps sin(beta)
    where the link is tilted about pin 1 only - an error proportional to the other axis's tilt;
    a tilt of the sensor about x shows as an offset of alpha."""
    eps = math.radians(0.5)
    b = np.linspace(-0.3, 0.3, 7)
    sig = device_signals(
        NOMINAL, poses(0.0, b), 0.0, only("inclinometer_misalignment", rotation=(0, 0, eps))
    )
    np.testing.assert_allclose(sig.alpha, np.arcsin(np.sin(eps) * np.sin(b)), atol=1e-9)
    tilt = math.radians(0.1)
    sig = device_signals(
        NOMINAL, poses(0.0, 0.0), 0.0, only("inclinometer_misalignment", rotation=(tilt, 0, 0))
    )
    np.testing.assert_allclose(sig.alpha, tilt, atol=1e-12)


def test_inclinometer_cross_axis_sensitivity() -> None:
    """Each axis senses a fraction of the other's gravity: with the link tilted about pin 1 only,
    alpha reads asin(c sin beta); beta reads its own tilt plus c' sin(alpha)."""
    b = np.linspace(-0.3, 0.3, 7)
    fx = only("inclinometer_cross_axis", alpha_from_beta=0.01, beta_from_alpha=-0.004)
    sig = device_signals(NOMINAL, poses(0.0, b), 0.0, fx)
    np.testing.assert_allclose(sig.alpha, np.arcsin(0.01 * np.sin(b)), atol=1e-12)
    np.testing.assert_allclose(sig.beta, b, atol=1e-12)
    a = np.linspace(-0.3, 0.3, 7)
    sig = device_signals(NOMINAL, poses(a, 0.0), 0.0, fx)
    np.testing.assert_allclose(sig.beta, np.arcsin(-0.004 * np.sin(a)), atol=1e-12)


def test_encoder_coupling_grows_with_link_and_platform_tilt() -> None:
    """What the encoder reads behind the lower U joint is not the Euler phi: the difference is
    zero with the platform level (the link's yokes are in phase: the lower joint undoes the
    upper's turn) and with the link vertical and the platform tilted about one axis, and grows
    with the product of the link's tilt and the platform's psi, about psi sin(beta)."""
    fx = only("encoder_coupling")
    assert fx.encoder_coupling.lower_axis == pytest.approx(math.pi / 2)
    b = np.array([0.05, 0.1, 0.2, 0.3])
    level = device_signals(NOMINAL, poses(0.15, b, phi=0.2), 0.0, fx)
    np.testing.assert_allclose(level.phi, 0.2, atol=1e-12)
    vertical = device_signals(NOMINAL, poses(0.0, 0.0, psi=0.1, phi=0.2), 0.0, fx)
    np.testing.assert_allclose(vertical.phi, 0.2, atol=1e-12)
    coupled = device_signals(NOMINAL, poses(0.0, b, psi=0.1, phi=0.2), 0.0, fx).phi - 0.2
    assert np.all(np.diff(np.abs(coupled)) > 0)
    np.testing.assert_allclose(coupled, 0.1 * np.sin(b), rtol=0.05)
    assert np.degrees(np.max(np.abs(coupled))) > 1.0  # far above the encoder's 10 arcsec
    # the yokes a quarter turn apart: a spin of about alpha beta with the platform level
    quarter = only("encoder_coupling", lower_axis=0.0)
    a = np.array([0.05, 0.1, 0.2])
    level = device_signals(NOMINAL, poses(a, a, phi=0.2), 0.0, quarter).phi - 0.2
    np.testing.assert_allclose(level, a * np.sin(a), rtol=0.05)


def test_lvdt_nonlinearity_against_stroke() -> None:
    """An S-shaped departure from the LVDT's straight line: zero at the centre and at both ends
    of its range, largest (0.25 % of the range) at +/- range / sqrt(3), odd in the stroke."""
    r = NOMINAL.lvdt_range
    x = np.array([-r, -r / math.sqrt(3), -0.3 * r, 0.0, 0.3 * r, r / math.sqrt(3), r])
    p = np.vstack([poses(0.1, -0.05, lvdt=v) for v in x])
    sig = device_signals(NOMINAL, p, 0.0, only("lvdt_nonlinearity", fraction=0.0025))
    err = sig.lvdt - x
    np.testing.assert_allclose(err[[0, 3, 6]], 0.0, atol=1e-9)
    np.testing.assert_allclose(np.abs(err[[1, 5]]), 0.0025 * r, rtol=1e-6)
    np.testing.assert_allclose(err, -err[::-1], atol=1e-9)
    assert np.max(np.abs(err)) == pytest.approx(0.0025 * r, rel=1e-6)


def test_link_sag_leans_the_inclinometer_towards_the_vertical() -> None:
    """The link bends under its weight: the inclinometer near the upper joint reads a smaller
    tilt than the chord's, by an amount proportional to the sine of the tilt and to the mass."""
    b = np.array([0.1, 0.2, 0.3])
    base = device_signals(NOMINAL, poses(0.0, b), 0.0, only("inclinometer_axes")).beta
    lean = []
    for mass in (5.0, 10.0):
        fx = dataclasses.replace(only("inclinometer_axes"), link_sag=effects.LinkSag(mass_kg=mass))
        lean.append(base - device_signals(NOMINAL, poses(0.0, b), 0.0, fx).beta)
    assert np.all(lean[0] > 0)
    np.testing.assert_allclose(lean[1], 2 * lean[0], rtol=1e-6)
    np.testing.assert_allclose(lean[0] / np.sin(b), lean[0][0] / np.sin(b[0]), rtol=0.01)
    s = effects.LinkSag()
    L = NOMINAL.L0
    x = s.sensor_at
    expect = s.mass_kg * effects.G * np.sin(b[0]) / L / (24 * s.flexural_rigidity)
    expect *= L**3 - 6 * L * x**2 + 4 * x**3
    assert lean[0][0] == pytest.approx(expect, rel=0.01)


def test_slider_lead_error_grows_with_travel() -> None:
    """The carriage runs ahead of (or behind) the motor's encoder by the screw's lead deviation,
    in proportion to the travel, plus a once-a-turn wobble."""
    motor = np.outer(np.linspace(0.0, 0.3, 31), np.ones(6))
    s = effects.SliderLead(wobble=0.0)
    c = effects.carriage(motor, np.zeros_like(motor), Effects(slider_lead=s))
    np.testing.assert_allclose(c - motor, motor * np.array(s.scale), atol=1e-15)
    assert np.max(np.abs(c - motor)[-1]) == pytest.approx(1.6e-4 * 0.3)
    w = effects.SliderLead(scale=(0.0,) * 6, wobble=2e-6)
    c = effects.carriage(motor, np.zeros_like(motor), Effects(slider_lead=w))
    d = c - motor
    assert np.max(np.abs(d)) <= 2e-6 and np.allclose(d[0], 2e-6 * np.sin(w.phase))


def test_backlash_depends_on_the_approach_direction() -> None:
    """The same motor position reached from below and from above leaves the carriage a backlash
    width apart, each half a width behind the motor; the synthetic campaign takes the direction
    from the order of its postures."""
    fx = Effects(slider_backlash=effects.SliderBacklash(width=20e-6))
    motor = np.full((2, 6), 0.15)
    approach = np.array([[1.0] * 6, [-1.0] * 6])
    c = effects.carriage(motor, approach, fx)
    np.testing.assert_allclose(c[0] - motor[0], -10e-6)
    np.testing.assert_allclose(c[1] - c[0], 20e-6)
    cmd = np.array([[0.1] * 6, [0.2] * 6, [0.15] * 6, [0.15] * 6])
    d = effects.approach_directions(cmd, np.full(6, 0.15))
    np.testing.assert_array_equal(d[:, 0], [-1, 1, -1, 0])
    # in a campaign: the true pose differs from the lead-free, play-free one by about the play
    a = synthesize(NOMINAL, 20, 2, errors="table1", effects=fx)
    b = synthesize(NOMINAL, 20, 2, errors="table1")
    lam_a = inverse_kinematics(a.truth, a.pose_true)
    lam_b = inverse_kinematics(b.truth, b.pose_true)
    np.testing.assert_allclose(np.abs(lam_a - lam_b), 10e-6, atol=1e-9)


def test_thermal_drift_grows_with_time() -> None:
    """The hall warms: at the same pose the LVDT reads less as the link grows (by L0 times its
    expansion), the platform's position grows with the structure, the inclinometer's zero moves;
    all in proportion to the time since the start."""
    fx = only("thermal_drift")
    d = fx.thermal_drift
    t = np.array([0.0, 1800.0, 3600.0, 7200.0])
    p = np.repeat(poses(0.1, 0.1), 4, axis=0)
    sig = device_signals(NOMINAL, p, t, fx)
    rise = d.rate_k_per_h * t / 3600
    np.testing.assert_allclose(
        sig.lvdt - sig.lvdt[0], -NOMINAL.L0 * d.link_per_k * rise, atol=1e-12
    )
    assert np.all(np.diff(sig.alpha) > 0)
    grown = effects.platform_pose(p, t, fx)
    np.testing.assert_allclose(
        grown[:, :3] / p[:, :3] - 1, np.outer(d.robot_per_k * rise, np.ones(3)), atol=1e-15
    )
    lam = np.full((4, 6), 0.15)
    j = effects.robot_joints(lam, np.zeros_like(lam), t, fx)
    np.testing.assert_allclose(lam / j - 1, np.outer(d.robot_per_k * rise, np.ones(6)), atol=1e-15)


def _leg_poses() -> np.ndarray:
    """Postures of the paper's workspace: level, shifted and tilted platforms."""
    return np.array(
        [
            [0.0, 0.0, NOMINAL.L0, 0.0, 0.0, 0.0],
            [0.08, -0.05, NOMINAL.L0 - 0.01, 0.1, -0.08, 0.2],
            [-0.1, 0.06, NOMINAL.L0 + 0.01, -0.1, 0.1, -0.25],
            [0.05, 0.12, NOMINAL.L0, 0.1, 0.1, 0.1],
        ]
    )


def _leg_forces(pose: np.ndarray, load: effects.PlatformLoad) -> np.ndarray:
    from sim_devices import leg_statics

    lg = leg_statics.legs(TRUTH, pose)
    mass = load.platform_mass_kg + load.device_mass_kg
    f, m = leg_statics.weight_load(lg, mass, np.asarray(load.centre_of_mass), load.leg_mass_kg)
    return leg_statics.leg_forces(lg, f, m)


def test_leg_forces_hold_the_platform() -> None:
    """The legs' axial forces balance the platform's weight (and its moment about P); at home
    every leg is in tension, elsewhere in the workspace some legs push."""
    from sim_devices import leg_statics

    load = effects.PlatformLoad()
    p = _leg_poses()
    lg = leg_statics.legs(TRUTH, p)
    t = _leg_forces(p, load)
    weight = (load.platform_mass_kg + load.device_mass_kg + 3 * load.leg_mass_kg) * effects.G
    np.testing.assert_allclose(np.einsum("nc,nci->ni", t, lg.u), [[0, 0, weight]] * 4, atol=1e-9)
    assert np.all(t[0] > 0) and np.any(t < 0)


def test_joint_clearance_follows_the_legs_load() -> None:
    """With play in the legs' joints, a leg in tension stands half its play longer, one in
    compression half its play shorter: the slider offsets are +/- play / 2 / (a.u), their sign
    that of the leg's force; the same leg changes sign between postures."""
    from sim_devices import leg_statics

    fx = only("joint_clearance", play=40e-6, friction=1e-3)
    p = _leg_poses()
    t = _leg_forces(p, fx.joint_clearance)
    off = effects.leg_offsets(TRUTH, inverse_kinematics(TRUTH, p), p, fx)
    lg = leg_statics.legs(TRUTH, p)
    np.testing.assert_allclose(off * lg.rail_cos, 20e-6 * np.sign(t), atol=1e-12)
    flips = np.any(t > 0, axis=0) & np.any(t < 0, axis=0)
    assert np.any(flips)  # the legs' play is not one constant leg length


def test_leg_compliance_stretches_the_legs_with_their_force() -> None:
    """The legs' stretch is their force times the chain's compliance (leg, screw along the rail,
    guide across it): in proportion to the load, a few micrometres for the paper's."""
    from sim_devices import leg_statics

    fx = only("leg_compliance")
    c = fx.leg_compliance
    p = _leg_poses()
    lam = inverse_kinematics(TRUTH, p)
    lg = leg_statics.legs(TRUTH, p)
    t = _leg_forces(p, c)
    k = lg.rail_cos**2
    compliance = 1 / c.leg_stiffness + k / c.axis_stiffness + (1 - k) / c.guide_stiffness
    off = effects.leg_offsets(TRUTH, lam, p, fx)
    np.testing.assert_allclose(off * lg.rail_cos, t * compliance, rtol=1e-12)
    assert 1e-6 < np.max(np.abs(off)) < 2e-5
    heavy = dataclasses.replace(
        c, platform_mass_kg=2 * c.platform_mass_kg, device_mass_kg=2 * c.device_mass_kg
    )
    heavy = dataclasses.replace(heavy, leg_mass_kg=2 * c.leg_mass_kg)
    double = effects.leg_offsets(TRUTH, lam, p, Effects(leg_compliance=heavy))
    np.testing.assert_allclose(double, 2 * off, rtol=1e-12)


def test_rail_straightness_bows_along_the_stroke() -> None:
    """A bowed rail puts the carriage off the model's straight rail by nothing at the stroke's
    ends and `bow` at mid-stroke: the slider offset is bow 4 s (1 - s) (u . normal) / (a.u)."""
    from sim_devices import leg_statics

    fx = only("rail_straightness")
    r = fx.rail_straightness
    p = np.repeat(_leg_poses()[:1], 3, axis=0)
    lo, hi = TRUTH.stroke[:, 0], TRUTH.stroke[:, 1]
    carriages = np.stack([lo, 0.5 * (lo + hi), hi])
    off = effects.leg_offsets(TRUTH, carriages, p, fx)
    np.testing.assert_allclose(off[[0, 2]], 0.0, atol=1e-15)
    lg = leg_statics.legs(TRUTH, p[:1])
    side, up = leg_statics.rail_normals(TRUTH.a)
    ang = np.asarray(r.direction)[:, None]
    normal = np.cos(ang) * side + np.sin(ang) * up
    expect = np.asarray(r.bow) * np.einsum("ci,ci->c", lg.u[0], normal) / lg.rail_cos[0]
    np.testing.assert_allclose(off[1], expect, rtol=1e-12)
    assert np.max(np.abs(off[1])) > 1e-6


@pytest.mark.parametrize("name", effects.LEG_EFFECTS)
def test_a_campaign_stands_where_the_legs_effects_put_it(name: str) -> None:
    """In a synthetic campaign with a leg effect alone, the true pose is the rigid true robot's
    at the motors plus the effect's slider offsets evaluated at that pose (the fixed point
    solved to well under a micrometre), and it differs from the pose without the effect."""
    fx = Effects.paper().only(name)
    a = synthesize(NOMINAL, 20, 2, errors="table1", effects=fx)
    b = synthesize(NOMINAL, 20, 2, errors="table1")
    ok = a.valid & b.valid
    lam_true = inverse_kinematics(a.truth, a.pose_true[ok])
    lam_b = inverse_kinematics(b.truth, b.pose_true[ok])  # the motors: no other effect acts
    expect = lam_b + effects.leg_offsets(a.truth, lam_b, a.pose_true[ok], fx)
    np.testing.assert_allclose(lam_true, expect, atol=2e-7)
    assert np.max(np.abs(lam_true - lam_b)) > 2e-6
    with pytest.raises(ValueError, match="need their slider offsets"):
        effects.robot_joints(lam_b, np.zeros_like(lam_b), np.zeros(len(lam_b)), fx)


# -- the rig file ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("effect", "key", "value", "field", "expected"),
    [
        ("u_joint_offsets", "upper", 0.4e-3, "upper", 0.4e-3),
        ("u_joint_offsets", "lower", -0.1e-3, "lower", -0.1e-3),
        (
            "inclinometer_misalignment",
            "rotation",
            [0.001, 0.0, 0.002],
            "rotation",
            (0.001, 0.0, 0.002),
        ),
        ("inclinometer_cross_axis", "alpha_from_beta", 0.008, "alpha_from_beta", 0.008),
        ("inclinometer_cross_axis", "beta_from_alpha", 0.002, "beta_from_alpha", 0.002),
        ("encoder_coupling", "lower_axis", 0.0, "lower_axis", 0.0),
        ("lvdt_nonlinearity", "fraction", 0.001, "fraction", 0.001),
        ("link_sag", "mass_kg", 7.0, "mass_kg", 7.0),
        ("link_sag", "flexural_rigidity", 2e4, "flexural_rigidity", 2e4),
        ("link_sag", "sensor_at", 0.1, "sensor_at", 0.1),
        ("slider_lead", "scale", [1e-4] * 6, "scale", (1e-4,) * 6),
        ("slider_lead", "wobble", 3e-6, "wobble", 3e-6),
        ("slider_lead", "phase", [0.5] * 6, "phase", (0.5,) * 6),
        ("slider_backlash", "width", 5e-5, "width", 5e-5),
        ("thermal_drift", "rate_k_per_h", 2.0, "rate_k_per_h", 2.0),
        ("thermal_drift", "robot_per_k", 1.2e-5, "robot_per_k", 1.2e-5),
        ("thermal_drift", "link_per_k", 2.4e-5, "link_per_k", 2.4e-5),
        ("thermal_drift", "inclinometer_zero_per_k", 5e-6, "inclinometer_zero_per_k", 5e-6),
        ("joint_clearance", "play", 6e-5, "play", 6e-5),
        ("joint_clearance", "friction", 5.0, "friction", 5.0),
        ("joint_clearance", "platform_mass_kg", 12.0, "platform_mass_kg", 12.0),
        ("leg_compliance", "device_mass_kg", 4.0, "device_mass_kg", 4.0),
        ("leg_compliance", "leg_mass_kg", 2.0, "leg_mass_kg", 2.0),
        ("leg_compliance", "centre_of_mass", [0.0, 0.01, 0.05], "centre_of_mass", (0, 0.01, 0.05)),
        ("leg_compliance", "leg_stiffness", 4e7, "leg_stiffness", 4e7),
        ("leg_compliance", "axis_stiffness", 5e7, "axis_stiffness", 5e7),
        ("leg_compliance", "guide_stiffness", 2e8, "guide_stiffness", 2e8),
        ("rail_straightness", "bow", [1e-5] * 6, "bow", (1e-5,) * 6),
        ("rail_straightness", "direction", [0.5] * 6, "direction", (0.5,) * 6),
    ],
)
def test_every_effects_key_reaches_its_setting(effect, key, value, field, expected) -> None:
    spec = SimSpec.model_validate({"errors": "paper", "effects": {effect: {key: value}}})
    fx = from_table(spec.errors, spec.effects.table()).effects
    assert getattr(getattr(fx, effect), field) == expected
    # on table1 a setting alone does not switch an effect on; enabled = true does
    spec = SimSpec.model_validate({"effects": {effect: {key: value}}})
    assert getattr(from_table(spec.errors, spec.effects.table()).effects, effect) is None
    spec = SimSpec.model_validate({"effects": {effect: {"enabled": True, key: value}}})
    assert (
        getattr(getattr(from_table(spec.errors, spec.effects.table()).effects, effect), field)
        == expected
    )


@pytest.mark.parametrize("name", EFFECTS)
def test_enabled_switches_each_effect(name: str) -> None:
    spec = SimSpec.model_validate({"errors": "paper", "effects": {name: {"enabled": False}}})
    p = from_table(spec.errors, spec.effects.table())
    assert p.effects.names == tuple(n for n in EFFECTS if n != name) and p.errors == ErrorModel()


@pytest.mark.parametrize(
    ("table", "key", "message"),
    [
        (
            {"u_joint_offsets": {"upper": 0.3}},
            "effects.u_joint_offsets.upper",
            "less than or equal to 0.005",
        ),
        ({"slider_lead": {"scale": [0.0, 0.0]}}, "effects.slider_lead.scale", "at least 6 items"),
        (
            {"lvdt_nonlinearity": {"fraction": -0.1}},
            "effects.lvdt_nonlinearity.fraction",
            "greater than or equal to 0",
        ),
        (
            {"link_sag": {"flexural_rigidity": 0.0}},
            "effects.link_sag.flexural_rigidity",
            "greater than 0",
        ),
        ({"encoder_coupling": {"gain": 1.0}}, "effects.encoder_coupling.gain", "Extra inputs"),
        ({"sag": {}}, "effects.sag", "Extra inputs"),
        (
            {"slider_backlash": {"enabled": "yes"}},
            "effects.slider_backlash.enabled",
            "valid boolean",
        ),
    ],
)
def test_bad_effects_settings_are_refused(table, key, message) -> None:
    with pytest.raises(Exception) as info:
        SimSpec.model_validate({"errors": "paper", "effects": table})
    text = str(info.value)
    assert key in text and message in text, text


# -- the real-time rig ---------------------------------------------------------------------------

DB = load_database()
CMD = [DB.get_message_by_name(f"SERVO_CMD{i}") for i in range(1, 7)]


def _move(rig: SimRig, targets: np.ndarray, seconds: float = 3.0) -> None:
    for spec, x in zip(CMD, targets, strict=True):
        data = spec.encode({"TARGET": float(x), "ENABLE": 1, "CLEAR_FAULT": 0, "SEQ": 1})
        rig.on_frame(can.Message(arbitration_id=spec.frame_id, data=data), 0.0, 0.0)
    rig.advance(seconds)


def test_the_real_time_rig_applies_the_same_effects() -> None:
    """SimRig with the paper's effects, moved to a tilted posture: the true pose is the true
    robot's at the carriages (lead error and backlash of the last move, the motors being what the
    encoders read) with the legs' effects at that pose, and what the device's sensors measure is
    `effects.device_signals` there; the encoder's angle is not the Euler phi."""
    fx = preset("paper").effects
    rig = SimRig(NOMINAL, TRUTH, SimConfig(effects=fx), ScaledClock(1.0))
    rig.advance(0.2)
    target = np.array([0.0, -0.03, NOMINAL.L0 + 0.004, 0.08, -0.05, 0.2])
    _move(rig, inverse_kinematics(NOMINAL, target[None])[0])
    motor = rig.sliders()
    approach = rig._approach[None]
    t = np.array([rig._signals_at[1]])
    legs = effects.leg_offsets(
        TRUTH, effects.carriage(motor[None], approach, fx), rig._tracker.pose[None], fx
    )
    joints = effects.robot_joints(motor[None], approach, t, fx, legs)
    fk_pose = effects.platform_pose(rig._tracker.pose[None], t, fx)
    np.testing.assert_allclose(
        inverse_kinematics(TRUTH, rig._tracker.pose[None]), joints, atol=1e-9
    )
    assert np.max(np.abs(joints - motor)) > 5e-6  # carriages are not where the motors are
    sig = device_signals(TRUTH, fk_pose, t, fx)
    np.testing.assert_allclose(rig.pose, fk_pose[0], atol=0)
    assert rig._readings == (float(sig.lvdt[0]), float(sig.alpha[0]), float(sig.beta[0]))
    assert rig._phi == float(sig.phi[0]) and abs(rig._phi - rig.pose[5]) > 1e-4
    plain = SimRig(NOMINAL, TRUTH, SimConfig(), ScaledClock(1.0))
    assert plain._phi is None and not plain.cfg.effects.active
