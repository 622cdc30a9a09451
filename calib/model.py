"""The error model of identification: eq. (3) against forward kinematics, and its Jacobians.

Pose errors are e = [x_m - x_c, y_m - y_c, z_m - z_c, phi_m - phi_c] (eq. 4): the measured position
from the device (eq. 3) and phi from the rotary encoder, minus the pose computed by forward
kinematics of the measured slider positions. The Jacobian of the computed pose by the parameters
follows from the implicit function theorem, dX/dp = -(dIK/dX)^-1 dIK/dp, all analytic.
"""

from __future__ import annotations

import numpy as np

from calib.device import device_position, device_position_jacobian
from calib.geometry import N_CHAINS, Geometry
from calib.kinematics import (
    ChainTerms,
    ForwardResult,
    chain_terms,
    forward_kinematics,
    pose_jacobian,
)
from calib.measurements import Measurements, SensorNoise
from calib.parameters import GAMMA_INDEX, L0_INDEX, N_PARAMS, N_PER_CHAIN, ParameterSpace
from calib.rotation import wrap_angle

POSE4 = (0, 1, 2, 5)  # the measured components x, y, z, phi of a pose


def measured_pose4(g: Geometry, m: Measurements) -> np.ndarray:
    """[x, y, z, phi] (N, 4) from the device readings."""
    return np.column_stack([device_position(g, m.lvdt, m.alpha, m.beta), m.phi])


def pose_errors(
    g: Geometry, m: Measurements, guess: np.ndarray | None = None
) -> tuple[np.ndarray, ForwardResult]:
    """Measured minus computed pose components (N, 4), NaN where forward kinematics failed."""
    if guess is None:
        guess = m.pose_cmd
    fk = forward_kinematics(g, m.joints, guess)
    e = measured_pose4(g, m) - fk.poses[:, POSE4]
    e[:, 3] = wrap_angle(e[:, 3])
    return e, fk


def ik_parameter_jacobian(
    space: ParameterSpace, p: np.ndarray, g: Geometry, poses: np.ndarray, t: ChainTerms
) -> np.ndarray:
    """dlambda_c/d(chain c's 9 parameters), shape (N, 6, 9), at poses with terms t."""
    _, da = space.rail_direction(p)
    n = poses.shape[0]
    out = np.empty((n, N_CHAINS, N_PER_CHAIN))
    out[:, :, 0:3] = np.einsum("nci,nij->ncj", t.n, t.rot)
    out[:, :, 3:6] = -t.n
    out[:, :, 6:8] = np.einsum("nci,cik->nck", -(t.lam / t.q)[..., None] * t.d, da)
    out[:, :, 8] = -g.l[None] / t.q
    return out


def expand_chain_blocks(block: np.ndarray) -> np.ndarray:
    """Scatter per-chain blocks (N, R, 6, 9) into full parameter columns (N, R, 56)."""
    n, r = block.shape[:2]
    full = np.zeros((n, r, N_PARAMS))
    full[:, :, :L0_INDEX] = block.reshape(n, r, N_CHAINS * N_PER_CHAIN)
    return full


def weighted_ik_jacobian(
    W: np.ndarray, block: np.ndarray, jx_position: np.ndarray, d_device: np.ndarray
) -> np.ndarray:
    """W d(lambda(X_m) - lambda_measured)/dp (N, 6, 56): the whitened IK-residual Jacobian from
    the whitening W (N, 6, 6), the per-chain derivatives `block` (N, 6, 9) of
    `ik_parameter_jacobian`, dIK/d(x, y, z) (N, 6, 3) and the measured position's derivatives
    by L0 and gamma (N, 3, 2), the only parameters that move it (`measured_device_jacobian`).

    The same matrix as W @ (D + jx_position @ dX_m/dp), D (N, 6, 56) holding each chain's
    derivatives in its own nine columns, formed from that structure: chain c's nine columns of
    W @ D are W[:, :, c] times block[:, c, :] (one broadcast product), and the measured
    position's two columns are a (6, 3) by (3, 2) product per posture, so no (N, 6, 6) by
    (N, 6, 56) product is formed."""
    n = block.shape[0]
    out = np.empty((n, N_CHAINS, N_PARAMS))
    chains = out[:, :, :L0_INDEX]
    chains.shape = (n, N_CHAINS, N_CHAINS, N_PER_CHAIN)  # a view: raises rather than copy
    np.multiply(W[:, :, :, None], block[:, None, :, :], out=chains)
    out[:, :, L0_INDEX:] = W @ (jx_position @ d_device)
    return out


def computed_pose_jacobian(
    space: ParameterSpace, p: np.ndarray, g: Geometry, poses: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """dX_c/dp (N, 6, 56) of the forward kinematics solutions `poses`, and (dIK/dX)^-1 (N, 6, 6)."""
    t = chain_terms(g, poses)
    jinv = np.linalg.inv(pose_jacobian(g, poses, t))
    dlam = ik_parameter_jacobian(space, p, g, poses, t)  # (N, 6, 9)
    block = -jinv[:, :, :, None] * dlam[:, None, :, :]  # (N, 6 pose, 6 chains, 9)
    return expand_chain_blocks(block), jinv


def measured_pose_jacobian(g: Geometry, m: Measurements) -> np.ndarray:
    """dX_m/dp (N, 4, 56): only L0 and gamma move the measured position."""
    out = np.zeros((len(m), 4, N_PARAMS))
    out[:, :3, L0_INDEX : GAMMA_INDEX + 1] = measured_device_jacobian(g, m)
    return out


def measured_device_jacobian(g: Geometry, m: Measurements) -> np.ndarray:
    """d(x, y, z)_m / d(L0, gamma) (N, 3, 2): the columns of dX_m/dp that are not zero."""
    dj = device_position_jacobian(g, m.lvdt, m.alpha, m.beta)
    return np.stack([dj.d_L0, dj.d_gamma], axis=2)


def device_covariance_components(g: Geometry, m: Measurements, noise: SensorNoise) -> np.ndarray:
    """Covariance (3, N, 4, 4) of the measured [x, y, z, phi] due to LVDT, inclinometer, encoder."""
    dj = device_position_jacobian(g, m.lvdt, m.alpha, m.beta)
    out = np.zeros((3, len(m), 4, 4))
    out[0, :, :3, :3] = noise.lvdt**2 * dj.d_lvdt[:, :, None] * dj.d_lvdt[:, None, :]
    for col in (dj.d_alpha, dj.d_beta):
        out[1, :, :3, :3] += noise.inclination**2 * col[:, :, None] * col[:, None, :]
    out[2, :, 3, 3] = noise.phi**2
    return out


def pose_error_components(
    g: Geometry, m: Measurements, jinv: np.ndarray, noise: SensorNoise
) -> np.ndarray:
    """Covariance components (4, N, 4, 4) of the pose errors: sliders (through FK), LVDT,
    inclinometer, rotary encoder, in the order of `SensorNoise`'s fields."""
    gsel = jinv[:, POSE4, :]
    joint = noise.joint**2 * gsel @ gsel.transpose(0, 2, 1)
    return np.concatenate([joint[None], device_covariance_components(g, m, noise)])


def whitening(cov: np.ndarray) -> np.ndarray:
    """W (N, k, k) with W cov W^T = I, from the Cholesky factor of each covariance."""
    return np.linalg.inv(np.linalg.cholesky(cov))


def pose_error_whitening(
    g: Geometry, m: Measurements, jinv: np.ndarray, noise: SensorNoise
) -> np.ndarray:
    """Whitening (N, 4, 4) of the pose errors: device noise plus slider noise through FK."""
    return whitening(pose_error_components(g, m, jinv, noise).sum(axis=0))


def ik_residual_components(
    g: Geometry, m: Measurements, poses: np.ndarray, noise: SensorNoise
) -> np.ndarray:
    """Covariance components (4, N, 6, 6) of the IK residuals lambda(X_m) - lambda_measured:
    sliders, then LVDT, inclinometer and rotary encoder carried through dIK/dX."""
    jx = pose_jacobian(g, poses)[:, :, POSE4]
    dev = device_covariance_components(g, m, noise)
    joint = np.broadcast_to(noise.joint**2 * np.eye(6), (len(m), 6, 6))
    return np.concatenate([joint[None], jx[None] @ dev @ jx.transpose(0, 2, 1)[None]])
