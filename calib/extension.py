"""The extended device model: U-joint offsets, the rotary encoder's coupling, the inclinometer's
alignment, on top of the paper's eq. (3) and (4).

Frames and conventions are the paper's (base frame O at the upper U joint, Z down along gravity,
X along the inclinometer's first axis; platform frame P at the lower U joint, z' along the rotary
encoder's axis; R = R_Y(theta) R_X(psi) R_z(phi)). SI units: m, rad, dimensionless factors.
Every parameter's nominal value is 0, which gives back the paper's model exactly.

The device chain, from the base to the platform:

1. Upper U joint. Its first axis is fixed in the base, horizontal, at azimuth `encoder.upper_axis`
   (k_u) from Y about Z; its second axis is carried by the first and is, at home, at k_u from X.
   With k_u = 0 the link's frame is R_L = R_Y(q1) R_X(q2), which at gamma = 90 deg is the
   paper's R_Y(beta) R_X(alpha): in general R_L = R_z(k_u) R_Y(q1) R_X(q2) R_z(-k_u), with q1, q2
   the joint angles that point the link's axis R_L z along the direction u of eq. (3).
2. The link, of length L0 + Lm between the joints (Lm the LVDT reading) along u.
3. Lower U joint. Its first axis is fixed in the link (the link frame's y axis turned by
   `encoder.lower_axis` (k_l) about the link's axis), its second axis is fixed in the encoder
   housing: R_H = R_L R_z(k_l) R_Y(q3) R_X(q4) R_z(-k_l), q3, q4 the joint angles that align the
   housing's z with the platform's z' = R z.
4. The rotary encoder, about z', between housing and platform: R = R_H R_z(phi_enc).

Parameters, by extension (select with their group names; each can be fixed by name):

- `ujoint`: the two axes of each U joint do not intersect.
  `ujoint.upper` (m): distance from the upper joint's first axis to its second one, along their
  common normal (the link's axis at home), positive towards P; the second axis is displaced by
  it along R_z(k_u) R_Y(q1) z, the common normal turned by the first joint angle only.
  `ujoint.lower` (m): likewise from the lower joint's first (link-side) axis to its second one,
  along R_L R_z(k_l) R_Y(q3) z, positive towards P. The paper's L0 keeps its meaning (the
  distance O-P at home), so the measured position is
  P = (L0 + Lm) u + d_u (R_z(k_u) R_Y(q1) z - u) + d_l (R_L R_z(k_l) R_Y(q3) z - u).
- `encoder`: what the encoder measures is phi_enc of item 4, not the Euler phi: they differ
  when link and platform tilt (by terms of the order of the product of the tilts).
  `encoder.upper_axis`, `encoder.lower_axis` (rad): k_u and k_l above. Without this extension
  the encoder is taken to read the Euler phi (the paper); with it, at k_u = k_l = 0, the chain
  above at its nominal axes.
- `inclinometer`: the readings are a linear map of the angles of eq. (3):
  alpha_m = (1 + s_a) alpha, beta_m = (1 + s_b) beta + c_b alpha, with
  `incl.scale_alpha` (s_a), `incl.scale_beta` (s_b) the axes' scale errors and `incl.cross_beta`
  (c_b) the second axis's sensitivity to the first (cross-axis sensitivity and a mounting
  misalignment about the link's axis). The first axis's sensitivity to the second is, to first
  order, the paper's gamma - 90 deg (the angle between the sensing axes) and is left to gamma.

Not modelled: zero offsets of the inclinometer's axes or of the encoder (a rotation of O about
gravity or of the platform's joint pattern: the chain parameters absorb them), the LVDT's
non-linearity, link sag, the sliders' lead error and backlash, thermal drift; the sensor noise
of the weighting is the paper model's (the extensions change it by a negligible amount).

Derivatives are exact (`calib.forward_mode`): by L0, gamma, the extension's parameters and the
computed pose's psi, theta, phi, all vectorised over postures.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable

import numpy as np

from calib import forward_mode as fm
from calib.device import device_readings
from calib.errors import InputError
from calib.geometry import Geometry
from calib.measurements import Measurements
from calib.rotation import wrap_angle

GROUPS: dict[str, tuple[str, ...]] = {
    "ujoint": ("ujoint.upper", "ujoint.lower"),
    "encoder": ("encoder.upper_axis", "encoder.lower_axis"),
    "inclinometer": ("incl.scale_alpha", "incl.scale_beta", "incl.cross_beta"),
}
EXTENSION_NAMES: tuple[str, ...] = tuple(n for names in GROUPS.values() for n in names)
"""Every extension parameter, in the order of the extension vectors (length 7)."""
N_EXTENSION = len(EXTENSION_NAMES)
UNITS = {
    "ujoint.upper": "m",
    "ujoint.lower": "m",
    "encoder.upper_axis": "rad",
    "encoder.lower_axis": "rad",
    "incl.scale_alpha": "1",
    "incl.scale_beta": "1",
    "incl.cross_beta": "1",
}
BOUND_WIDTH = {"m": 0.02, "rad": 0.5, "1": 0.1}
"""Half-widths of the bounds around the nominal (0) by unit."""

_IDX = {n: i for i, n in enumerate(EXTENSION_NAMES)}
# variables of the forward-mode derivatives: L0, gamma, psi, theta, phi, the extension parameters
_N_VARS = 5 + N_EXTENSION


def parse_extensions(spec: str | Iterable[str]) -> tuple[str, ...]:
    """The extension groups named by `spec` ("ujoint,encoder" or a sequence; `all` for every
    group), in the canonical order; raises InputError naming an unknown one."""
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    wanted: set[str] = set()
    for item in items:
        item = item.strip()
        if not item:
            continue
        if item == "all":
            wanted.update(GROUPS)
        elif item in GROUPS:
            wanted.add(item)
        else:
            raise InputError(
                "--model-extension",
                item,
                f"is not a model extension (known: {', '.join(GROUPS)}, all)",
            )
    return tuple(g for g in GROUPS if g in wanted)


def extension_names(groups: Iterable[str]) -> tuple[str, ...]:
    """The parameters of the groups, in EXTENSION_NAMES order."""
    gs = set(groups)
    return tuple(n for g, names in GROUPS.items() if g in gs for n in names)


def units_of(name: str) -> str:
    """'m', 'rad' or '1' (dimensionless) for an extension parameter."""
    return UNITS[name]


@dataclasses.dataclass(frozen=True)
class DeviceErrors:
    """Pose errors of the extended model and their exact derivatives.

    e (N, 4): [x, y, z] measured (extended eq. 3) minus computed, and the encoder's reading
    minus what the model predicts it reads (wrapped); d_device (N, 4, 2) by L0, gamma;
    d_extension (N, 4, 7) by the extension parameters (EXTENSION_NAMES order); d_pose (N, 4, 6)
    by the computed pose X_c (x, y, z, psi, theta, phi). None when not asked for."""

    e: np.ndarray
    d_device: np.ndarray | None = None
    d_extension: np.ndarray | None = None
    d_pose: np.ndarray | None = None


def _link_frame(u: list[fm.Dual], k_u: fm.Dual, zero: fm.Dual, one: fm.Dual):
    """R_L of the upper U joint pointing its axis along u, and the offset direction
    R_z(k_u) R_Y(q1) z of its second axis."""
    ck, sk = fm.cos(k_u), fm.sin(k_u)
    vx = ck * u[0] + sk * u[1]
    vy = ck * u[1] - sk * u[0]
    vz = u[2]
    rxz = fm.sqrt(vx * vx + vz * vz)
    s1, c1 = vx / rxz, vz / rxz
    a = fm.matmul(fm.rot_y(c1, s1, zero, one), fm.rot_x(rxz, -vy, zero, one))
    rz = fm.rot_z(ck, sk, zero, one)
    r_l = fm.matmul(fm.matmul(rz, a), fm.transpose(rz))
    w_u = fm.matvec(rz, [s1, zero, c1])
    return r_l, w_u


def _lower_joint(r_l, r, k_l: fm.Dual, zero: fm.Dual, one: fm.Dual):
    """R_H of the lower U joint (link frame r_l, platform r) and the offset direction of its
    second axis R_L R_z(k_l) R_Y(q3) z."""
    ck, sk = fm.cos(k_l), fm.sin(k_l)
    rz = fm.rot_z(ck, sk, zero, one)
    zp = [r[0][2], r[1][2], r[2][2]]
    t = fm.matvec(fm.transpose(fm.matmul(r_l, rz)), zp)  # z' in the joint's frame
    rxz = fm.sqrt(t[0] * t[0] + t[2] * t[2])
    s3, c3 = t[0] / rxz, t[2] / rxz
    b = fm.matmul(fm.rot_y(c3, s3, zero, one), fm.rot_x(rxz, -t[1], zero, one))
    r_lz = fm.matmul(r_l, rz)
    r_h = fm.matmul(fm.matmul(r_lz, b), fm.transpose(rz))
    w_l = fm.matvec(r_lz, [s3, zero, c3])
    return r_h, w_l


def _model(
    L0: float,
    gamma: float,
    q: np.ndarray,
    lvdt: np.ndarray,
    alpha_m: np.ndarray,
    beta_m: np.ndarray,
    poses: np.ndarray,
    groups: tuple[str, ...],
) -> tuple[list[fm.Dual], fm.Dual]:
    """The measured position (3 Duals) and the predicted encoder reading (a Dual)."""
    n = len(lvdt)
    var = lambda v, k: fm.Dual.variable(np.broadcast_to(np.asarray(v, float), (n,)), k, _N_VARS)  # noqa: E731
    zero = fm.Dual.constant(np.zeros(n), _N_VARS)
    one = fm.Dual.constant(np.ones(n), _N_VARS)
    L0d, gam = var(L0, 0), var(gamma, 1)
    psi, theta, phi = var(poses[:, 3], 2), var(poses[:, 4], 3), var(poses[:, 5], 4)
    p = {name: var(q[i], 5 + i) for i, name in enumerate(EXTENSION_NAMES)}
    alpha = (zero + alpha_m) / (1.0 + p["incl.scale_alpha"])
    beta = (beta_m - p["incl.cross_beta"] * alpha) / (1.0 + p["incl.scale_beta"])
    sa, ca, sb, cb = fm.sin(alpha), fm.cos(alpha), fm.sin(beta), fm.cos(beta)
    sg, cg = fm.sin(gam), fm.cos(gam)
    u = [
        sg * sb * ca - sg * cg * sa * (1.0 - cb),
        cg * cg * sa - sa - sa * cb * cg * cg - cg * sb * ca,
        cb * ca - cg * sb * sa,
    ]
    length = L0d + lvdt
    pos = [length * ui for ui in u]
    phi_pred = phi
    if "ujoint" in groups or "encoder" in groups:
        r_l, w_u = _link_frame(u, p["encoder.upper_axis"], zero, one)
        c, s = fm.cos, fm.sin
        r = fm.matmul(
            fm.matmul(fm.rot_y(c(theta), s(theta), zero, one), fm.rot_x(c(psi), s(psi), zero, one)),
            fm.rot_z(c(phi), s(phi), zero, one),
        )
        r_h, w_l = _lower_joint(r_l, r, p["encoder.lower_axis"], zero, one)
        if "ujoint" in groups:
            d_u, d_l = p["ujoint.upper"], p["ujoint.lower"]
            pos = [pos[i] + d_u * (w_u[i] - u[i]) + d_l * (w_l[i] - u[i]) for i in range(3)]
        if "encoder" in groups:
            m = fm.matmul(fm.transpose(r_h), r)
            phi_pred = fm.arctan2(m[1][0], m[0][0])
    return pos, phi_pred


def device_errors(
    L0: float,
    gamma: float,
    q: np.ndarray,
    m: Measurements,
    poses: np.ndarray,
    groups: tuple[str, ...],
    *,
    jac: bool = True,
) -> DeviceErrors:
    """Pose errors (eq. 4 under the extended model) of measurements m against the computed poses
    (N, 6), with device parameters L0, gamma and extension vector q (7,); groups not in `groups`
    are left out of the model whatever q holds."""
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    pos, phi_pred = _model(L0, gamma, q, m.lvdt, m.alpha, m.beta, poses, groups)
    xm, dxm = fm.stack(pos)
    e = np.column_stack([xm - poses[:, :3], wrap_angle(m.phi - phi_pred.v)])
    if not jac:
        return DeviceErrors(e)
    d = np.concatenate([dxm, -phi_pred.d[:, None, :]], axis=1)  # (N, 4, K)
    d_pose = np.zeros((len(e), 4, 6))
    d_pose[:, :, 3:] = d[:, :, 2:5]
    d_pose[:, 0, 0] = d_pose[:, 1, 1] = d_pose[:, 2, 2] = -1.0
    return DeviceErrors(e, d[:, :, 0:2], d[:, :, 5:], d_pose)


def extended_readings(
    g: Geometry,
    q: np.ndarray,
    poses: np.ndarray,
    groups: tuple[str, ...] = tuple(GROUPS),
    *,
    tol: float = 1e-14,
    max_iter: int = 50,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The readings (lvdt, alpha_m, beta_m, phi_m), each (N,), that the extended device gives at
    the true poses (N, 6): the inverse of `device_errors` (errors exactly zero), by fixed-point
    iteration on the position eq. (3) is asked to reach. Raises ValueError if it does not
    converge."""
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    q = np.asarray(q, dtype=float)
    target = poses[:, :3].copy()
    aim = target.copy()
    s_a, s_b, c_b = (q[_IDX[k]] for k in ("incl.scale_alpha", "incl.scale_beta", "incl.cross_beta"))
    for _ in range(max_iter):
        lvdt, alpha, beta = device_readings(g, aim)
        alpha_m = (1.0 + s_a) * alpha
        beta_m = (1.0 + s_b) * beta + c_b * alpha
        pos, phi_pred = _model(g.L0, g.gamma, q, lvdt, alpha_m, beta_m, poses, groups)
        xm = np.stack([p.v for p in pos], axis=1)
        miss = xm - target
        if np.max(np.abs(miss), initial=0.0) < tol:
            return lvdt, alpha_m, beta_m, wrap_angle(phi_pred.v)
        aim = aim - miss
    raise ValueError("the extended device's readings did not converge")
