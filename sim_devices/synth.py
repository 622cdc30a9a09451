"""Synthetic campaigns without any I/O: what a run on the simulated rig would record.

Postures are planned with the nominal model inside the measurement subspace, commanded as slider
positions by nominal inverse kinematics, reached by servos with their control error, and then the
true robot's forward kinematics gives the pose the device measures. Readings pass through the
sensor models. A posture whose true pose leaves the LVDT range, or whose true forward kinematics
fails, is kept with valid = False, as a real run would keep it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from calib import Geometry, Measurements, device_readings, forward_kinematics, inverse_kinematics
from calib.workspace import Workspace, sample_postures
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
    errors: ErrorModel | None = None,
    sensors: SensorModel | None = None,
    workspace: Workspace | None = None,
    truth: Geometry | None = None,
) -> SynthCampaign:
    """A seeded synthetic campaign of n_postures postures on a true rig derived from `nominal`."""
    rng = np.random.default_rng(seed)
    errors = errors or ErrorModel()
    sensors = sensors or SensorModel()
    truth = truth if truth is not None else true_geometry(nominal, errors, rng)
    pose_cmd = sample_postures(nominal, n_postures, rng, workspace)
    return _measure(nominal, truth, pose_cmd, sensors, rng, seed)


def synthesize_at(
    nominal: Geometry,
    truth: Geometry,
    pose_cmd: np.ndarray,
    seed: int,
    *,
    sensors: SensorModel | None = None,
) -> SynthCampaign:
    """What the simulated rig records at the given commanded poses (N, 6) of a plan: commanded
    by nominal inverse kinematics, reached with the servos' control error on the `truth` rig,
    read through the sensor models; a posture whose true pose leaves the LVDT range, or whose true
    forward kinematics fails, is kept with valid = False."""
    rng = np.random.default_rng(seed)
    pose_cmd = np.atleast_2d(np.asarray(pose_cmd, dtype=float))
    return _measure(nominal, truth, pose_cmd, sensors or SensorModel(), rng, seed)


def _measure(
    nominal: Geometry,
    truth: Geometry,
    pose_cmd: np.ndarray,
    sensors: SensorModel,
    rng: np.random.Generator,
    seed: int,
) -> SynthCampaign:
    """The rig at `pose_cmd` (N, 6): commanded by nominal inverse kinematics, reached with the
    servos' control error on `truth`, read through the sensor models (in this order of draws
    from `rng`); a posture whose true forward kinematics fails or whose true pose leaves the
    LVDT range is kept with valid = False."""
    n = len(pose_cmd)
    lam_act = servo_position(inverse_kinematics(nominal, pose_cmd), sensors, rng)
    fk = forward_kinematics(truth, lam_act, pose_cmd)
    pose_true = fk.poses
    valid = fk.converged.copy()
    lvdt, alpha, beta = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    if np.any(valid):
        lvdt[valid], alpha[valid], beta[valid] = device_readings(truth, pose_true[valid, :3])
    with np.errstate(invalid="ignore"):
        valid &= np.abs(lvdt) <= truth.lvdt_range
    joints = slider_reading(lam_act, sensors, rng)
    lvdt_m = lvdt_reading(np.nan_to_num(lvdt), sensors, rng)
    alpha_m = decode_inclinometer(inclinometer_code(np.nan_to_num(alpha), sensors, rng), sensors)
    beta_m = decode_inclinometer(inclinometer_code(np.nan_to_num(beta), sensors, rng), sensors)
    phi_m = decode_rotary(rotary_count(np.nan_to_num(pose_true[:, 5]), sensors, rng), sensors)
    for arr in (lvdt_m, alpha_m, beta_m, phi_m):
        arr[~valid] = np.nan
    meas = Measurements(joints, lvdt_m, alpha_m, beta_m, phi_m, pose_cmd)
    return SynthCampaign(nominal, truth, pose_cmd, pose_true, meas, valid, seed)
