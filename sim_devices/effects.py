"""Non-geometric and device-side effects of the simulated rig: what makes a real calibration
stop well short of the sensors' resolution.

The identifier's model (54 chain parameters + L0, gamma; the paper's eq. (2)-(4)) describes a
robot of rigid, exactly built chains and a device that is a line from O to P read by ideal
sensors. The effects below are what the real rig adds to that. Each is named (`EFFECTS`), has a
settings class whose defaults are the magnitudes of the "paper" preset, and is off (None) in
`errors = "table1"`. Magnitudes and their sources:

- `u_joint_offsets` (UJointOffsets): the pins of each U joint of the device link do not
  intersect; `upper` (0.25 mm) and `lower` (0.15 mm) are the distances between the pins along
  their common normal, positive towards the platform (geometry and signs:
  `sim_devices.device_chain`). Engineering estimate: the position tolerance of a machined cross
  and its yokes, a few tenths of a millimetre.
- `inclinometer_axes` (InclinometerAxes): what a biaxial inclinometer really measures. Each axis
  senses gravity along its sensitive direction on the link, sin(reading) = s . Z; eq. (3) takes
  the readings for the upper U joint's pin angles, and the alpha axis reads
  asin(sin alpha cos beta) instead of alpha (up to about 0.4 deg at the workspace's corners).
  Exact geometry, no magnitude to choose (`sim_devices.device_chain`).
- `inclinometer_misalignment` (InclinometerMisalignment): the sensing axes sit turned on the
  link by a small rotation vector `rotation` (rad, in the link frame): 0.1 deg about x and y
  (engineering estimate: a sensor block screwed to a machined face) and 0.5 deg about the link's
  axis z (a comparable dual-axis servo inclinometer's data sheet gives 0.5 deg typical
  misalignment of each axis to its housing).
- `inclinometer_cross_axis` (InclinometerCrossAxis): each axis also senses a fraction of the
  gravity component along the other axis's direction: `alpha_from_beta` 0.5 %,
  `beta_from_alpha` -0.3 %. Engineering estimate: a servo inclinometer's pendulum responds to
  the cross axis through its own alignment and flexure, of the order of sin(0.5 deg) = 0.9 % at
  most.
- `encoder_coupling` (EncoderCoupling): the rotary encoder sits behind the lower U joint and
  reads the platform's turn relative to its housing, whose orientation the two U joints set; it
  differs from the Euler phi by a spin of second order in the tilts of link and platform. Exact
  geometry (`sim_devices.device_chain`); the one setting is the layout of the link's yokes,
  `lower_axis`: 90 deg (pins 2 and 3 parallel, the yokes in phase; the default) or 0 (a quarter
  turn apart, the nominal of `calib.extension`). In phase, the spin vanishes with the platform
  level and is about psi sin(beta) (0.3 deg RMS after calibration over the default workspace);
  a quarter turn apart it is also about alpha beta with the platform level, twice as large. The
  default is the layout whose residual matches the paper's phi after calibration (0.42 deg),
  which nothing else of the rig moves by more than a few thousandths of a degree.
- `lvdt_nonlinearity` (LvdtNonlinearity): the LVDT's reading departs from a straight line by an
  S-shaped error whose largest value is `fraction` (0.25 %) of its full range (+/-12.7 mm), that
  is 32 um: the non-linearity DC-operated LVDTs of this class are commonly specified with
  (+/-0.25 % of full range output; an engineering figure, not checked against the HCA 500's
  own data sheet).
- `link_sag` (LinkSag): the link bends under its own weight as a beam pinned at both ends; the
  inclinometer, `sensor_at` (0.08 m) below the upper joint, reads the bent link's slope there,
  which leans towards the vertical by q / (24 EI) (L^3 - 6 L x^2 + 4 x^3), q = m g sin(tilt) / L.
  `mass_kg` 5 kg (about half of the paper's 11 kg device), `flexural_rigidity` 1.3e4 N m^2
  (engineering estimate: an aluminium tube of 50 mm outside diameter and 5 mm wall): a few
  microradians, kept because it is there, not because it matters.
- `slider_lead` (SliderLead): the ball screws' travel deviates from their nominal 10 mm lead,
  proportionally (`scale`, one per axis, within +/-1.7e-4: +/-50 um per 300 mm, a rolled screw
  of accuracy class C7) and periodically once a turn (`wobble`, 2 um, engineering estimate).
  The slider encoders sit on the motors: they read the screw's angle, not the carriage.
- `slider_backlash` (SliderBacklash): play of `width` (20 um, engineering estimate for a screw
  nut and coupling without preload) between motor and carriage: the carriage stands `width` / 2
  behind the motor, against the direction of the move that brought it there.
- `thermal_drift` (ThermalDrift): the laboratory warms at `rate_k_per_h` (0.5 K/h, engineering
  estimate of a hall through a working day) from the campaign's start; the robot's steel
  structure grows by 11.5e-6 /K about O (`robot_per_k`), the device link's aluminium by 23e-6 /K
  (`link_per_k`), and the inclinometer's zero drifts by `inclinometer_zero_per_k` (10 urad/K:
  2 arcsec/K, a comparable servo inclinometer's data-sheet temperature coefficient of zero).

- `joint_clearance` (JointClearance): play in each leg's passive joints (the two R joints at the
  carriage, the S joint at the platform). The legs hold the platform against its weight and the
  device's pull (`sim_devices.leg_statics`); each leg's joints sit against the side of their
  play the leg's force pushes them to, so a leg in tension is longer by half its `play`, one in
  compression shorter by as much, the change taken up smoothly over `friction` (N) of axial
  force. Over the paper's workspace the legs' forces range from about -20 to +90 N: some legs
  change from compression to tension between postures, which no leg length of the paper's model
  describes. `play` 40 um: the sum along a leg of the radial play of two pins in reamed bores
  (an H7/g6 fit of a 10 mm pin: 5 to 29 um) and of a ball joint's (a plain spherical bearing of
  normal clearance, 10 to 35 um), taken at about a third of the three's largest sum
  (engineering estimate). `friction` 2 N: engineering estimate of the force over which a
  joint's play is taken up.
- `leg_compliance` (LegCompliance): the legs, the sliders' screws and carriages give under the
  same loads: each leg's length from carriage to S joint grows by t (1 / k_leg + (a.u)^2 /
  k_axis + (1 - (a.u)^2) / k_guide), t its axial force, u its direction and a its rail's (the
  Jacobian-transpose stiffness model with the compliances in series). Loads (engineering
  estimates): `platform_mass_kg` 8 kg (an aluminium platform of about 0.4 m across, 15 mm
  thick, with its six S joints and the encoder's mount), `device_mass_kg` 5.5 kg (half the
  paper's 11 kg device: its telescopic link carries no axial force, so the platform carries
  the lower half), `leg_mass_kg` 1 kg a leg (half at the S joint), the centre of mass
  `centre_of_mass` 20 mm below P. Stiffnesses (engineering estimates): `leg_stiffness` 2.5e7
  N/m (E A / l of an aluminium tube of 30 mm x 3 mm and 0.69 m), `axis_stiffness` 3e7 N/m (a
  16 mm ball screw's shaft, an unpreloaded nut and the support bearings in series),
  `guide_stiffness` 1e8 N/m (a profile rail's carriage on its frame, across the rail). A few
  micrometres: kept because it is there.
- `rail_straightness` (RailStraightness): each rail, mounted on its frame, bows off the straight
  line the model's A0 and a describe: the carriage runs `bow` (m, one per rail) off it at
  mid-stroke, zero at both ends of the stroke (a parabola), in the direction `direction` (rad,
  one per rail) of the rail's normal plane (0: horizontal across the rail). Up to 15 um:
  engineering estimate for a profile rail of normal accuracy class (running parallelism of
  about 10 um over 300 mm) on a machined mounting face (flatness of the same order).

The functions are pure and vectorised over postures: `robot_joints` (motor positions to the
joint values of the true robot's forward kinematics, with the legs' effects that `leg_offsets`
evaluates at the true pose), `platform_pose` (the thermal growth of the pose) and
`device_signals` (what each device sensor measures at a true pose, before its noise and
converter). `sim_devices.synth` and the real-time rig (`sim_devices.rig`) call the same
functions. Not modelled: play and compliance of the device link's joints (they carry the lower
half's weight, vertical in every posture: an offset of P along Z that changes by a few
micrometres with the pins' tilt, the rest of which the model's base parameters absorb), the
LVDT's and the encoder's mounts (the telescopic link carries no axial load and the encoder's
shaft only its seal's friction torque: below a micrometre and a microradian), the servo
transient's effect on the backlash (the carriage takes the flank of the commanded move),
temperature gradients, sensor dynamics.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from typing import Any, NamedTuple

import numpy as np

from calib import Geometry, device_readings
from sim_devices import device_chain, leg_statics
from sim_devices.truth import ErrorModel

G = 9.80665  # m/s^2
LEAD = 0.010  # m: the ball screws' nominal lead (the rig's sensor table)


@dataclasses.dataclass(frozen=True)
class UJointOffsets:
    upper: float = 0.25e-3
    lower: float = 0.15e-3


@dataclasses.dataclass(frozen=True)
class InclinometerAxes:
    """No setting: exact geometry."""


@dataclasses.dataclass(frozen=True)
class InclinometerMisalignment:
    rotation: tuple[float, float, float] = (math.radians(0.1), math.radians(0.1), math.radians(0.5))


@dataclasses.dataclass(frozen=True)
class InclinometerCrossAxis:
    alpha_from_beta: float = 0.005
    beta_from_alpha: float = -0.003


@dataclasses.dataclass(frozen=True)
class EncoderCoupling:
    """`lower_axis`: the lower U joint's link-side pin, turned from the link's y about the link's
    axis (rad; pi / 2: parallel to the upper joint's link-side pin)."""

    lower_axis: float = math.pi / 2


@dataclasses.dataclass(frozen=True)
class LvdtNonlinearity:
    fraction: float = 0.0025


@dataclasses.dataclass(frozen=True)
class LinkSag:
    mass_kg: float = 5.0
    flexural_rigidity: float = 1.3e4
    sensor_at: float = 0.08


@dataclasses.dataclass(frozen=True)
class SliderLead:
    scale: tuple[float, ...] = (1.5e-4, -1.0e-4, 0.8e-4, -1.6e-4, 1.2e-4, -0.5e-4)
    wobble: float = 2e-6
    phase: tuple[float, ...] = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0)


@dataclasses.dataclass(frozen=True)
class SliderBacklash:
    width: float = 20e-6


@dataclasses.dataclass(frozen=True)
class PlatformLoad:
    """What the legs hold: the platform and the device's lower half, their centre of mass at
    `centre_of_mass` (m from P, platform frame; +z' is down at home), and half of each leg."""

    platform_mass_kg: float = 8.0
    device_mass_kg: float = 5.5
    leg_mass_kg: float = 1.0
    centre_of_mass: tuple[float, float, float] = (0.0, 0.0, 0.02)


@dataclasses.dataclass(frozen=True)
class JointClearance(PlatformLoad):
    play: float = 40e-6
    friction: float = 2.0


@dataclasses.dataclass(frozen=True)
class LegCompliance(PlatformLoad):
    leg_stiffness: float = 2.5e7
    axis_stiffness: float = 3e7
    guide_stiffness: float = 1e8


@dataclasses.dataclass(frozen=True)
class RailStraightness:
    bow: tuple[float, ...] = (15e-6, -10e-6, 12e-6, -15e-6, 8e-6, 10e-6)
    direction: tuple[float, ...] = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0)


@dataclasses.dataclass(frozen=True)
class ThermalDrift:
    rate_k_per_h: float = 0.5
    robot_per_k: float = 11.5e-6
    link_per_k: float = 23e-6
    inclinometer_zero_per_k: float = 10e-6


SETTINGS: dict[str, type] = {
    "u_joint_offsets": UJointOffsets,
    "inclinometer_axes": InclinometerAxes,
    "inclinometer_misalignment": InclinometerMisalignment,
    "inclinometer_cross_axis": InclinometerCrossAxis,
    "encoder_coupling": EncoderCoupling,
    "lvdt_nonlinearity": LvdtNonlinearity,
    "link_sag": LinkSag,
    "slider_lead": SliderLead,
    "slider_backlash": SliderBacklash,
    "thermal_drift": ThermalDrift,
    "joint_clearance": JointClearance,
    "leg_compliance": LegCompliance,
    "rail_straightness": RailStraightness,
}
EFFECTS: tuple[str, ...] = tuple(SETTINGS)
PRESETS: tuple[str, ...] = ("table1", "none", "paper")
DEVICE_EFFECTS = (
    "u_joint_offsets",
    "inclinometer_axes",
    "inclinometer_misalignment",
    "inclinometer_cross_axis",
    "encoder_coupling",
    "lvdt_nonlinearity",
    "link_sag",
    "thermal_drift",
)
LEG_EFFECTS = ("joint_clearance", "leg_compliance", "rail_straightness")


@dataclasses.dataclass(frozen=True)
class Effects:
    """Which effects act and their settings (None: off). `Effects()` is none at all."""

    u_joint_offsets: UJointOffsets | None = None
    inclinometer_axes: InclinometerAxes | None = None
    inclinometer_misalignment: InclinometerMisalignment | None = None
    inclinometer_cross_axis: InclinometerCrossAxis | None = None
    encoder_coupling: EncoderCoupling | None = None
    lvdt_nonlinearity: LvdtNonlinearity | None = None
    link_sag: LinkSag | None = None
    slider_lead: SliderLead | None = None
    slider_backlash: SliderBacklash | None = None
    thermal_drift: ThermalDrift | None = None
    joint_clearance: JointClearance | None = None
    leg_compliance: LegCompliance | None = None
    rail_straightness: RailStraightness | None = None

    @classmethod
    def paper(cls) -> Effects:
        """Every effect at the magnitudes stated in this module's docstring."""
        return cls(**{name: kind() for name, kind in SETTINGS.items()})

    @property
    def active(self) -> bool:
        return any(getattr(self, name) is not None for name in EFFECTS)

    @property
    def loads_legs(self) -> bool:
        """Whether an effect of the legs acts (`robot_joints` then needs `leg_offsets`)."""
        return any(getattr(self, name) is not None for name in LEG_EFFECTS)

    @property
    def names(self) -> tuple[str, ...]:
        """The effects that act, in `EFFECTS` order."""
        return tuple(name for name in EFFECTS if getattr(self, name) is not None)

    def without(self, *names: str) -> Effects:
        """These effects off, the others as they are."""
        _check_names(names)
        return dataclasses.replace(self, **dict.fromkeys(names))

    def only(self, *names: str) -> Effects:
        """Only these effects, with their settings here or, if off here, the paper's."""
        _check_names(names)
        return Effects(**{n: getattr(self, n) or SETTINGS[n]() for n in names})


def _check_names(names: Iterable[str]) -> None:
    unknown = [n for n in names if n not in SETTINGS]
    if unknown:
        raise ValueError(f"unknown effect {unknown[0]!r} (one of: {', '.join(EFFECTS)})")


class Preset(NamedTuple):
    """A true rig's errors by name: the geometric errors and the effects."""

    errors: ErrorModel
    effects: Effects


def preset(name: str, *, disable: Iterable[str] = (), only: Iterable[str] | None = None) -> Preset:
    """The named preset ("table1": Table-I-like geometric errors, no effects; "none": the
    nominal rig, ideal; "paper": table1's geometric errors and every effect), with the effects
    in `disable` switched off, or only those in `only` on."""
    if name not in PRESETS:
        raise ValueError(f"unknown error preset {name!r} (one of: {', '.join(PRESETS)})")
    errors = ErrorModel.none() if name == "none" else ErrorModel()
    fx = Effects.paper() if name == "paper" else Effects()
    if only is not None:
        fx = Effects.paper().only(*only)
    return Preset(errors, fx.without(*disable))


def from_table(name: str, table: Mapping[str, Mapping[str, Any]] | None) -> Preset:
    """The preset `name` with the rig file's `[sim.effects]` table applied: per effect,
    `enabled` (true/false; default: the preset's) and its settings (default: the paper's)."""
    base = preset(name)
    fx = base.effects
    for effect, values in (table or {}).items():
        _check_names([effect])
        values = dict(values)
        enabled = values.pop("enabled", None)
        current = getattr(fx, effect)
        on = current is not None if enabled is None else bool(enabled)
        settings = None
        if on:
            kind = SETTINGS[effect]
            fields = {f.name for f in dataclasses.fields(kind)}
            bad = set(values) - fields
            if bad:
                raise ValueError(f"{effect}: unknown setting {sorted(bad)[0]!r}")
            given = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
            settings = dataclasses.replace(current or kind(), **given)
        fx = dataclasses.replace(fx, **{effect: settings})
    return Preset(base.errors, fx)


# -- the robot side ------------------------------------------------------------------------------


def temperature_rise(t: np.ndarray, fx: Effects) -> np.ndarray:
    """K above the campaign's start at clock times t (s)."""
    d = fx.thermal_drift
    t = np.asarray(t, dtype=float)
    return np.zeros_like(t) if d is None else d.rate_k_per_h * t / 3600.0


def approach_directions(commands: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The direction (+1, -1; 0 for no move) of each axis's move into each commanded posture,
    the postures (N, 6) visited in order from the slider positions `start` (6,)."""
    cmd = np.atleast_2d(np.asarray(commands, dtype=float))
    prev = np.vstack([np.asarray(start, dtype=float)[None], cmd[:-1]])
    return np.sign(cmd - prev)


def carriage(motor: np.ndarray, approach: np.ndarray, fx: Effects) -> np.ndarray:
    """Where the sliders' carriages stand (N, 6) when the motors, read by the slider encoders,
    stand at `motor` (N, 6) after moves in the directions `approach` (N, 6): lead error, then
    backlash."""
    x = np.asarray(motor, dtype=float)
    out = x.copy()
    if fx.slider_lead is not None:
        s = fx.slider_lead
        out = out + np.asarray(s.scale) * x
        out = out + s.wobble * np.sin(2.0 * math.pi * x / LEAD + np.asarray(s.phase))
    if fx.slider_backlash is not None:
        out = out - 0.5 * fx.slider_backlash.width * np.asarray(approach, dtype=float)
    return out


def leg_offsets(g: Geometry, carriages: np.ndarray, pose: np.ndarray, fx: Effects) -> np.ndarray:
    """The slider offsets (N, 6) at which the rigid true robot `g` stands where the robot with
    the legs' effects stands, its carriages at `carriages` (N, 6) and its platform at `pose`
    (N, 6): the legs' play taken up by their axial forces, their elastic stretch, and the
    rails' bow (first order, `sim_devices.leg_statics`)."""
    pose = np.atleast_2d(np.asarray(pose, dtype=float))
    lg = leg_statics.legs(g, pose)
    dl = np.zeros((len(pose), 6))
    for load in (fx.joint_clearance, fx.leg_compliance):
        if load is None:
            continue
        force, moment = leg_statics.weight_load(
            lg,
            load.platform_mass_kg + load.device_mass_kg,
            np.asarray(load.centre_of_mass),
            load.leg_mass_kg,
        )
        t = leg_statics.leg_forces(lg, force, moment)
        if isinstance(load, JointClearance):
            dl = dl + 0.5 * load.play * np.tanh(t / load.friction)
        else:
            c2 = lg.rail_cos**2
            compliance = 1.0 / load.leg_stiffness + c2 / load.axis_stiffness
            compliance = compliance + (1.0 - c2) / load.guide_stiffness
            dl = dl + t * compliance
    if fx.rail_straightness is not None:
        r = fx.rail_straightness
        side, up = leg_statics.rail_normals(g.a)
        ang = np.asarray(r.direction, dtype=float)[:, None]
        normal = np.cos(ang) * side + np.sin(ang) * up  # (6, 3)
        lo, hi = g.stroke[:, 0], g.stroke[:, 1]
        s = (np.asarray(carriages, dtype=float) - lo) / (hi - lo)
        e = 4.0 * s * (1.0 - s) * np.asarray(r.bow, dtype=float)  # (N, 6) off the line
        e = np.nan_to_num(e)  # a rail without stroke limits in the geometry: straight
        dl = dl + e * np.einsum("nci,ci->nc", lg.u, normal)
    return leg_statics.slider_equivalent(lg, dl)


def robot_joints(
    motor: np.ndarray,
    approach: np.ndarray,
    t: np.ndarray,
    fx: Effects,
    legs: np.ndarray | None = None,
) -> np.ndarray:
    """The slider positions (N, 6) at which the true geometry's forward kinematics gives the
    robot's pose up to its thermal growth (`platform_pose`): the carriages' positions, plus
    `legs`, the legs' effects as slider offsets (N, 6; `leg_offsets` at the pose where the
    platform stands, needed when one of them acts), over the structure's growth factor (every
    length of the robot grows alike about O, so the pose's position grows by that factor and its
    orientation is unchanged)."""
    c = carriage(motor, approach, fx)
    if fx.loads_legs:
        if legs is None:
            raise ValueError("the legs' effects need their slider offsets (leg_offsets)")
        c = c + legs
    if fx.thermal_drift is None:
        return c
    return c / (1.0 + fx.thermal_drift.robot_per_k * temperature_rise(t, fx))[:, None]


def platform_pose(pose: np.ndarray, t: np.ndarray, fx: Effects) -> np.ndarray:
    """The true pose (N, 6) from the forward kinematics at `robot_joints`: its position grown
    with the structure."""
    if fx.thermal_drift is None:
        return pose
    out = np.array(pose, dtype=float)
    out[:, :3] *= (1.0 + fx.thermal_drift.robot_per_k * temperature_rise(t, fx))[:, None]
    return out


# -- the device side -----------------------------------------------------------------------------


class DeviceSignals(NamedTuple):
    """What each device sensor measures (N,): the LVDT's displacement (m), the inclinometer's two
    angles (rad, each the asin of the gravity it senses), the rotary encoder's angle (rad)."""

    lvdt: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    phi: np.ndarray


def lvdt_error(displacement: np.ndarray, full_range: float, fraction: float) -> np.ndarray:
    """The LVDT's departure from its straight line: (3 sqrt(3) / 2) e R (x^3 - x), x the
    displacement over the range R, largest (e R) at x = +/- 1 / sqrt(3), zero at the centre and
    at both ends."""
    x = np.asarray(displacement, dtype=float) / full_range
    return 1.5 * math.sqrt(3.0) * fraction * full_range * (x**3 - x)


def _rotation_vector(v: tuple[float, float, float]) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    angle = float(np.linalg.norm(v))
    if angle == 0.0:
        return np.eye(3)
    return device_chain.axis_rotation(v / angle, np.array(angle))


def _sag_rotation(g: Geometry, joints: device_chain.DeviceJoints, s: LinkSag) -> np.ndarray:
    """Rotations (N, 3, 3), in O, of the link's tangent at the inclinometer from its chord."""
    u = joints.link[..., :, 2]
    k = np.cross(u, device_chain.Z)
    sin_tilt = np.linalg.norm(k, axis=1)
    length = joints.stroke
    x = s.sensor_at
    q = s.mass_kg * G * sin_tilt / length
    slope = q / (24.0 * s.flexural_rigidity) * (length**3 - 6.0 * length * x**2 + 4.0 * x**3)
    axis = np.where(sin_tilt[:, None] > 0, k / np.maximum(sin_tilt, 1e-300)[:, None], [1, 0, 0])
    return device_chain.axis_rotation(axis, slope)


def _inclinometer(
    g: Geometry, joints: device_chain.DeviceJoints, t: np.ndarray, fx: Effects
) -> tuple[np.ndarray, np.ndarray]:
    """The inclinometer's two angles: the pin angles (eq. (3)'s ideal), or with
    `inclinometer_axes` the asin of the gravity each axis senses; the other inclinometer effects
    add their change of the sensed gravity either way."""
    perturbed = (
        fx.inclinometer_misalignment is not None
        or fx.inclinometer_cross_axis is not None
        or fx.link_sag is not None
        or fx.thermal_drift is not None
    )
    if fx.inclinometer_axes is None and not perturbed:
        return joints.q_alpha, joints.q_beta
    frame = joints.link
    ideal = device_chain.gravity_components(frame, g.gamma)
    if fx.link_sag is not None:
        frame = _sag_rotation(g, joints, fx.link_sag) @ frame
    if fx.inclinometer_misalignment is not None:
        frame = frame @ _rotation_vector(fx.inclinometer_misalignment.rotation)
    sensed = device_chain.gravity_components(frame, g.gamma)
    if fx.inclinometer_cross_axis is not None:
        c = fx.inclinometer_cross_axis
        sensed = np.stack(
            [
                sensed[:, 0] + c.alpha_from_beta * sensed[:, 1],
                sensed[:, 1] + c.beta_from_alpha * sensed[:, 0],
            ],
            axis=1,
        )
    if fx.thermal_drift is not None:
        zero = fx.thermal_drift.inclinometer_zero_per_k * temperature_rise(t, fx)
        sensed = sensed + zero[:, None]
    angles = np.arcsin(np.clip(sensed, -1.0, 1.0))
    if fx.inclinometer_axes is None:  # the ideal pin angles plus the other effects' change
        angles = np.stack([joints.q_alpha, joints.q_beta], axis=1) + (
            angles - np.arcsin(np.clip(ideal, -1.0, 1.0))
        )
    return angles[:, 0], angles[:, 1]


def device_signals(
    g: Geometry, pose: np.ndarray, t: np.ndarray | float, fx: Effects
) -> DeviceSignals:
    """What the device's sensors measure at the true poses (N, 6) of the true geometry `g` at
    clock times `t` (s, (N,) or one number), before their noise and converters. With no device
    effect this is eq. (3)'s inverse and the Euler phi, exactly as without effects."""
    pose = np.atleast_2d(np.asarray(pose, dtype=float))
    t = np.broadcast_to(np.asarray(t, dtype=float), (len(pose),))
    if not any(getattr(fx, name) is not None for name in DEVICE_EFFECTS):
        lvdt, alpha, beta = device_readings(g, pose[:, :3])
        return DeviceSignals(lvdt, alpha, beta, pose[:, 5].copy())
    off = fx.u_joint_offsets
    enc = fx.encoder_coupling
    joints = device_chain.solve_joints(
        g,
        pose,
        0.0 if off is None else off.upper,
        0.0 if off is None else off.lower,
        0.0 if enc is None else enc.lower_axis,
    )
    L0 = g.L0
    if fx.thermal_drift is not None:
        L0 = g.L0 * (1.0 + fx.thermal_drift.link_per_k * temperature_rise(t, fx))
    lvdt = joints.stroke - L0
    if fx.lvdt_nonlinearity is not None:
        lvdt = lvdt + lvdt_error(lvdt, g.lvdt_range, fx.lvdt_nonlinearity.fraction)
    alpha, beta = _inclinometer(g, joints, t, fx)
    phi = pose[:, 5].copy()
    if fx.encoder_coupling is not None:
        phi = device_chain.encoder_angle(pose, joints.housing)
    return DeviceSignals(lvdt, alpha, beta, phi)
