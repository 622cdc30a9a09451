"""The weighted output-error Jacobian of eq. (4), assembled without the dense 56-column blocks.

The computed pose depends on chain c's nine parameters only through lambda_c, so by the implicit
function theorem dX_c/dp_(c,k) = -(dIK/dX)^-1[:, c] dlambda_c/dp_(c,k): one outer product per
posture instead of a (N, 6, 6, 9) block scattered into 56 columns and multiplied by the
whitening with einsum (`calib.model.computed_pose_jacobian`, which this module matches to
rounding). Vectorised over postures; nothing here solves anything or checks assembly: the poses
must be forward-kinematics solutions of the geometry (finite).
"""

from __future__ import annotations

import numpy as np

from calib.geometry import Geometry
from calib.kinematics import chain_terms, pose_jacobian
from calib.model import POSE4, ik_parameter_jacobian
from calib.parameters import L0_INDEX, N_PARAMS, N_PER_CHAIN, ParameterSpace


def pose_derivatives(jinv: np.ndarray, dlam: np.ndarray, free: np.ndarray) -> np.ndarray:
    """dX_c/dp (N, 6, nf) over the free parameters from the factors of `chain_derivatives`."""
    n = jinv.shape[0]
    out = np.zeros((n, 6, int(free.sum())))
    chain_free = free[:L0_INDEX]
    k = int(chain_free.sum())
    if k == L0_INDEX:  # every chain parameter free: write the products in place
        view = out[:, :, :L0_INDEX]
        view.shape = (n, 6, 6, dlam.shape[2])  # a view: raises rather than copy
        np.multiply(jinv[:, :, :, None], -dlam[:, None, :, :], out=view)
    else:
        chains = -(jinv[:, :, :, None] * dlam[:, None, :, :]).reshape(n, 6, L0_INDEX)
        out[:, :, :k] = chains[:, :, chain_free]
    return out


def chain_derivatives(
    space: ParameterSpace, p: np.ndarray, g: Geometry, poses: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(dIK/dX)^-1 (N, 6, 6) and dlambda_c/d(chain c's 9 parameters) (N, 6, 9) at the FK
    solutions `poses` of g = space.to_geometry(p): the two factors of dX_c/dp, which
    `pose_derivatives` multiplies out into (N, 6, nf)."""
    t = chain_terms(g, poses)
    jinv = np.linalg.inv(pose_jacobian(g, poses, t))
    return jinv, ik_parameter_jacobian(space, p, g, poses, t)


def weighted_fk_jacobian(
    W: np.ndarray, jinv: np.ndarray, dlam: np.ndarray, d_device: np.ndarray, free: np.ndarray
) -> np.ndarray:
    """d(W e)/dp (4N, nf) of the whitened pose errors e = X_m - X_c[POSE4] from the factors of
    `chain_derivatives` and the measured position's derivatives by L0 and gamma (N, 3, 2,
    `calib.model.measured_device_jacobian`), rows posture by posture: W (dX_m/dp -
    dX_c/dp[POSE4]) without forming dX_c/dp. Chain c's nine columns are
    (W (dIK/dX)^-1[POSE4])[:, :, c] times dlambda_c/dp_c (one broadcast product over (N, 4, 6,
    9)); the measured position moves with L0 and gamma only, which do not move the computed
    pose, and the measured phi with neither."""
    n = jinv.shape[0]
    wj = W @ jinv[:, POSE4, :]  # (N, 4, 6)
    out = np.empty((n, 4, N_PARAMS))
    chains = out[:, :, :L0_INDEX]
    chains.shape = (n, 4, dlam.shape[1], N_PER_CHAIN)  # a view: raises rather than copy
    np.multiply(wj[:, :, :, None], dlam[:, None, :, :], out=chains)
    out[:, :, L0_INDEX:] = W[:, :, :3] @ d_device
    if not free.all():
        out = out[:, :, free]
    return out.reshape(n * 4, -1)


def linear_pose_change(jinv: np.ndarray, dlam: np.ndarray, dp: np.ndarray) -> np.ndarray:
    """dX_c/dp @ dp (N, 6) for a change dp (56,) of every parameter, from the factors of
    `chain_derivatives`: -(dIK/dX)^-1 (dlambda_c/dp_c . dp_c) per posture."""
    per_chain = np.einsum("nck,ck->nc", dlam, dp[:L0_INDEX].reshape(dlam.shape[1], N_PER_CHAIN))
    return -(jinv @ per_chain[:, :, None])[:, :, 0]
