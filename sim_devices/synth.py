"""Synthetic campaigns without any I/O: what a run on the simulated rig would record.

Postures are planned with the nominal model inside the measurement subspace, commanded as slider
positions by nominal inverse kinematics, reached by servos with their control error, and then the
true robot's forward kinematics gives the pose the device measures. Readings pass through the
sensor models. A posture whose true pose leaves the LVDT range, or whose true forward kinematics
fails, is kept with valid = False, as a real run would keep it.

`errors` is an `ErrorModel` (geometric errors only) or a preset's name ("table1", "none",
"paper": `sim_devices.effects.PRESETS`); the effects of `sim_devices.effects` act when the preset
has them or `effects` is given: the servos stand where they are commanded (with their control
error) on the motors' encoders, the carriages follow with the screws' lead error and backlash,
the postures are visited in the order given, `seconds_per_posture` apart (the clock of the
thermal drift), and the device's sensors read what `effects.device_signals` says.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from calib import Geometry, Measurements, device_readings, forward_kinematics, inverse_kinematics
from calib.workspace import Workspace, sample_postures
from sim_devices.effects import (
    LEG_EFFECTS,
    Effects,
    approach_directions,
    carriage,
    device_signals,
    leg_offsets,
    platform_pose,
    preset,
    robot_joints,
)
from sim_devices.sensors import (
    SensorModel,
    decode_inclinometer,
    decode_rotary,
    inclinometer_code,
    lvdt_reading,
    rotary_count,
    servo_position,
    slider_reading,
)
from sim_devices.truth import ErrorModel, true_geometry

SECONDS_PER_POSTURE = 30.0  # s: move, settle and sample, as a campaign of the real rig paces it
# the legs' effects depend on the pose they act at: solved by fixed-point passes from the pose
# without them (each pass leaves a few hundredths of the last one's change, which is tens of um)
LEG_PASSES = 2
LEGS_OFF = dict.fromkeys(LEG_EFFECTS)


@dataclasses.dataclass(frozen=True, eq=False)
class SynthCampaign:
    """A synthetic campaign: the nominal and true geometries and the posture table."""

    nominal: Geometry
    truth: Geometry
    pose_cmd: np.ndarray
    pose_true: np.ndarray
    measurements: Measurements
    valid: np.ndarray
    seed: int


def synthesize(
    nominal: Geometry,
    n_postures: int,
    seed: int,
    *,
    errors: ErrorModel | str | None = None,
    sensors: SensorModel | None = None,
    workspace: Workspace | None = None,
    truth: Geometry | None = None,
    effects: Effects | None = None,
    seconds_per_posture: float = SECONDS_PER_POSTURE,
) -> SynthCampaign:
    """A seeded synthetic campaign of n_postures postures on a true rig derived from `nominal`:
    `errors` an ErrorModel or a preset's name (default "table1"); `effects` (default: the
    preset's, none for an ErrorModel) overrides the preset's effects."""
    rng = np.random.default_rng(seed)
    errors, effects = _errors_and_effects(errors, effects)
    sensors = sensors or SensorModel()
    truth = truth if truth is not None else true_geometry(nominal, errors, rng)
    pose_cmd = sample_postures(nominal, n_postures, rng, workspace)
    return _measure(nominal, truth, pose_cmd, sensors, rng, seed, effects, seconds_per_posture)


def _errors_and_effects(
    errors: ErrorModel | str | None, effects: Effects | None
) -> tuple[ErrorModel, Effects]:
    if isinstance(errors, str):
        p = preset(errors)
        return p.errors, p.effects if effects is None else effects
    return errors or ErrorModel(), effects or Effects()


def synthesize_at(
    nominal: Geometry,
    truth: Geometry,
    pose_cmd: np.ndarray,
    seed: int,
    *,
    sensors: SensorModel | None = None,
    effects: Effects | None = None,
    seconds_per_posture: float = SECONDS_PER_POSTURE,
) -> SynthCampaign:
    """What the simulated rig records at the given commanded poses (N, 6) of a plan, visited in
    this order: commanded by nominal inverse kinematics, reached with the servos' control error
    on the `truth` rig (with `effects`, none by default), read through the sensor models; a
    posture whose true pose leaves the LVDT range, or whose true forward kinematics fails, is
    kept with valid = False."""
    rng = np.random.default_rng(seed)
    pose_cmd = np.atleast_2d(np.asarray(pose_cmd, dtype=float))
    fx = effects or Effects()
    return _measure(
        nominal, truth, pose_cmd, sensors or SensorModel(), rng, seed, fx, seconds_per_posture
    )


def _measure(
    nominal: Geometry,
    truth: Geometry,
    pose_cmd: np.ndarray,
    sensors: SensorModel,
    rng: np.random.Generator,
    seed: int,
    effects: Effects | None = None,
    seconds_per_posture: float = SECONDS_PER_POSTURE,
) -> SynthCampaign:
    """The rig at `pose_cmd` (N, 6): commanded by nominal inverse kinematics, reached with the
    servos' control error on `truth`, read through the sensor models (in this order of draws
    from `rng`); a posture whose true forward kinematics fails or whose true pose leaves the
    LVDT range is kept with valid = False."""
    n = len(pose_cmd)
    fx = effects or Effects()
    lam_cmd = inverse_kinematics(nominal, pose_cmd)
    lam_act = servo_position(lam_cmd, sensors, rng)
    if fx.active:
        home = inverse_kinematics(nominal, np.array([[0.0, 0.0, nominal.L0, 0.0, 0.0, 0.0]]))[0]
        t = np.arange(n) * seconds_per_posture
        approach = approach_directions(lam_cmd, home)
        lam_fk = robot_joints(lam_act, approach, t, dataclasses.replace(fx, **LEGS_OFF))
        fk = forward_kinematics(truth, lam_fk, pose_cmd)
        for _ in range(LEG_PASSES if fx.loads_legs else 0):  # the legs' loads at the true pose
            at = np.where(fk.converged[:, None], fk.poses, pose_cmd)
            legs = leg_offsets(truth, carriage(lam_act, approach, fx), at, fx)
            fk = forward_kinematics(truth, robot_joints(lam_act, approach, t, fx, legs), at)
        pose_true = platform_pose(fk.poses, t, fx)
    else:
        fk = forward_kinematics(truth, lam_act, pose_cmd)
        pose_true = fk.poses
    valid = fk.converged.copy()
    lvdt, alpha, beta = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    phi = np.full(n, np.nan)
    if np.any(valid) and fx.active:
        sig = device_signals(truth, pose_true[valid], t[valid], fx)
        lvdt[valid], alpha[valid], beta[valid], phi[valid] = sig
    elif np.any(valid):
        lvdt[valid], alpha[valid], beta[valid] = device_readings(truth, pose_true[valid, :3])
    if not fx.active:
        phi = pose_true[:, 5]
    with np.errstate(invalid="ignore"):
        valid &= np.abs(lvdt) <= truth.lvdt_range
    joints = slider_reading(lam_act, sensors, rng)
    lvdt_m = lvdt_reading(np.nan_to_num(lvdt), sensors, rng)
    alpha_m = decode_inclinometer(inclinometer_code(np.nan_to_num(alpha), sensors, rng), sensors)
    beta_m = decode_inclinometer(inclinometer_code(np.nan_to_num(beta), sensors, rng), sensors)
    phi_m = decode_rotary(rotary_count(np.nan_to_num(phi), sensors, rng), sensors)
    for arr in (lvdt_m, alpha_m, beta_m, phi_m):
        arr[~valid] = np.nan
    meas = Measurements(joints, lvdt_m, alpha_m, beta_m, phi_m, pose_cmd)
    return SynthCampaign(nominal, truth, pose_cmd, pose_true, meas, valid, seed)
