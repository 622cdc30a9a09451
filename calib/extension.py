"""The extended device model: U-joint offsets, the rotary encoder read across the lower U joint,
what the inclinometer really senses and its alignment, the LVDT's scale and non-linearity, on
top of the paper's eq. (3) and (4).

Frames and conventions are the paper's (base frame O at the upper U joint, Z down along gravity;
platform frame P at the lower U joint, z' along the rotary encoder's axis; R = R_Y(theta)
R_X(psi) R_z(phi)). SI units: m, rad, dimensionless factors. Every extension parameter's nominal
value (`NOMINAL`) is 0 but `encoder.lower_axis`'s, 90 deg. The device, from the base to the
platform (R_a(t): the turn by t about the unit a):

1. Upper U joint. Pin 1 is fixed in the base, through O, along n = (cos gamma, sin gamma, 0)
   (the paper's gamma; Y at 90 deg); turned by q_beta it gives F1 = R_n(q_beta). Pin 2 is
   carried by it along F1 x; turned by q_alpha it gives the link's frame
   R_L = R_n(q_beta) R_X(q_alpha), whose z is the link's axis u. Eq. (3) is exactly
   u = R_L z with alpha = q_alpha, beta = q_beta: the paper takes the inclinometer's readings for
   these pin angles.
2. `ujoint.upper` (m): pin 2 crosses the line through O along F1 z at this distance from O
   (the pins' common normal; positive towards P, 0 when the pins intersect).
3. The link: from pin 2 along u, L0 + Lm to pin 3 (Lm the LVDT's displacement); so L0 + Lm is
   the distance between pins 2 and 3.
4. Lower U joint. Pin 3 is fixed in the link along R_L R_z(k) y, k = `encoder.lower_axis`
   (rad), turned by p1; pin 4 is carried by it and the encoder housing's frame is
   R_M = R_L R_z(k) R_Y(p1) R_X(p2) R_z(-k), whose z is the platform's z' (p1, p2 follow from
   z'). Two layouts are built: the link's yokes in phase, pin 3 parallel to pin 2, k = 90 deg
   (the nominal), and a quarter turn apart, k = 0 (with a plumb link the housing then turns as
   R_Y(p1) R_X(p2), the Euler convention's R_Y(theta) R_X(psi)). They differ in the encoder's
   spin by terms of second order in the tilts, too much for one to be a small correction of
   the other: with `encoder.lower_axis` free the identification solves from both and keeps the
   better fit; fixed, it is held at 90 deg. `ujoint.lower` (m): P lies at this distance beyond
   pin 3 along R_L R_z(k) R_Y(p1) z (positive towards the platform).
   So P = (L0 + Lm) u + d_upper F1 z + d_lower R_L R_z(k) R_Y(p1) z.
5. Rotary encoder (`encoder`): it reads the platform's turn about z' relative to the housing,
   R = R_M R_z(phi_enc), not the Euler phi (they differ by a spin of second order in the tilts
   of link and platform). Without the `encoder` extension the model takes the Euler phi (the
   paper).
6. Inclinometer (`inclinometer`): each axis senses gravity along its sensitive direction, in
   the link frame y for alpha and (-sin gamma, cos gamma, 0) for beta, both turned by the sensor's
   mounting misalignment, the rotation vector (`incl.misalign_x`, `incl.misalign_y`,
   `incl.misalign_z`) (rad, link frame): g_i = Z . (R_L R_mis s_i). Each axis also senses a
   fraction c = `incl.cross_axis` of the other's: sin(alpha_m) = g_a + c g_b,
   sin(beta_m) = g_b + c g_a. A sensor whose axes sense c_a g_b and c_b g_a has c = (c_a + c_b) / 2;
   the other half, c_a = -c_b, has exactly the first-order effect of a turn about the link's
   axis, so `incl.misalign_z` stands for that turn plus (c_a - c_b) / 2 (for gamma = 90 deg: two
   parameters with one effect cannot both be identified). The pin angles are solved from the
   readings (Newton, per posture). Without the extension the readings are the pin angles.
7. LVDT (`lvdt`): the displacement from the reading m, x = (1 + s) m + c m^3 / R^2, R the
   nominal geometry's LVDT range, s = `lvdt.scale`, c = `lvdt.cubic` (a linear and an S-shaped
   departure from the data sheet's volts per metre).

Weakly identifiable by nature: the misalignment about x and y is, to first order, a turn of O
about gravity's horizontal axes, which the chain parameters absorb in part; `incl.misalign_z`
and `incl.cross_axis` are, to first order, gamma's own effect and a turn of O about Z. The
identification reports them (singular values, correlations) and they can be fixed.

Not modelled: zero offsets of the encoder (the platform's joint pattern absorbs it), link sag,
the sliders' lead error and backlash, thermal drift, joint clearances; the sensor noise of the
weighting is the paper model's (the extensions change it negligibly).

Derivatives are exact (`calib.forward_mode`; the pin angles' by the implicit function theorem
at the Newton solution): by L0, gamma, the extension's parameters and the computed pose's psi,
theta, phi, vectorised over postures.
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
    "encoder": ("encoder.lower_axis",),
    "inclinometer": ("incl.misalign_x", "incl.misalign_y", "incl.misalign_z", "incl.cross_axis"),
    "lvdt": ("lvdt.scale", "lvdt.cubic"),
}
EXTENSION_NAMES: tuple[str, ...] = tuple(n for names in GROUPS.values() for n in names)
"""Every extension parameter, in the order of the extension vectors."""
N_EXTENSION = len(EXTENSION_NAMES)
UNITS = {
    "ujoint.upper": "m",
    "ujoint.lower": "m",
    "encoder.lower_axis": "rad",
    "incl.misalign_x": "rad",
    "incl.misalign_y": "rad",
    "incl.misalign_z": "rad",
    "incl.cross_axis": "1",
    "lvdt.scale": "1",
    "lvdt.cubic": "1",
}
BOUND_WIDTH = {"m": 0.02, "rad": 0.15, "1": 0.1}
"""Half-widths of the bounds around the nominal (0) by unit."""

LAYOUT_QUARTER_TURN = 0.0
"""`encoder.lower_axis` of a lower U joint whose pin 3 is a quarter turn from pin 2."""
LAYOUT_IN_PHASE = float(np.pi / 2)
"""`encoder.lower_axis` of a lower U joint whose pin 3 is parallel to pin 2 (yokes in phase)."""
NOMINAL = np.zeros(len(EXTENSION_NAMES))
NOMINAL[EXTENSION_NAMES.index("encoder.lower_axis")] = LAYOUT_IN_PHASE
"""Nominal values: 0, but the in-phase layout of the lower U joint."""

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


def active_mask(groups: Iterable[str]) -> np.ndarray:
    """Boolean mask (N_EXTENSION,) of the parameters of the groups."""
    return np.isin(np.array(EXTENSION_NAMES), extension_names(groups))


def units_of(name: str) -> str:
    """'m', 'rad' or '1' (dimensionless) for an extension parameter."""
    return UNITS[name]


@dataclasses.dataclass(frozen=True)
class DeviceErrors:
    """Pose errors of the extended model and their exact derivatives.

    e (N, 4): [x, y, z] measured (extended eq. 3) minus computed, and the encoder's reading
    minus what the model predicts it reads (wrapped); d_device (N, 4, 2) by L0, gamma;
    d_extension (N, 4, N_EXTENSION) by the extension parameters (EXTENSION_NAMES order);
    d_pose (N, 4, 6) by the computed pose X_c (x, y, z, psi, theta, phi). None when not asked."""

    e: np.ndarray
    d_device: np.ndarray | None = None
    d_extension: np.ndarray | None = None
    d_pose: np.ndarray | None = None


class _Ctx:
    """The Duals of one evaluation: zero, one and the parameters, with K derivative columns."""

    def __init__(self, n: int, k: int) -> None:
        self.n, self.k = n, k
        self.zero = fm.Dual.constant(np.zeros(n), k)
        self.one = fm.Dual.constant(np.ones(n), k)

    def const(self, v) -> fm.Dual:
        return fm.Dual.constant(np.broadcast_to(np.asarray(v, float), (self.n,)).copy(), self.k)

    def var(self, v, j: int) -> fm.Dual:
        return fm.Dual.variable(np.broadcast_to(np.asarray(v, float), (self.n,)), j, self.k)


def _pins(c: _Ctx, qa: fm.Dual, qb: fm.Dual, gam: fm.Dual) -> tuple[fm.Mat, list[fm.Dual]]:
    """R_L = R_n(q_beta) R_X(q_alpha) and F1 z."""
    n1 = [fm.cos(gam), fm.sin(gam), c.zero]
    f1 = fm.axis_rotation(n1, fm.cos(qb), fm.sin(qb), c.zero, c.one)
    r_l = fm.matmul(f1, fm.rot_x(fm.cos(qa), fm.sin(qa), c.zero, c.one))
    return r_l, [f1[0][2], f1[1][2], f1[2][2]]


def _sensed(c: _Ctx, r_l: fm.Mat, gam: fm.Dual, p: dict[str, fm.Dual]) -> list[fm.Dual]:
    """sin of what the inclinometer's two axes read: the gravity they sense, mixed."""
    rm = fm.rotation_vector(
        [p["incl.misalign_x"], p["incl.misalign_y"], p["incl.misalign_z"]], c.one
    )
    row = [r_l[2][0], r_l[2][1], r_l[2][2]]  # Z in the link frame
    zm = [row[0] * rm[0][j] + row[1] * rm[1][j] + row[2] * rm[2][j] for j in range(3)]
    g_a = zm[1]
    g_b = zm[1] * fm.cos(gam) - zm[0] * fm.sin(gam)
    c_x = p["incl.cross_axis"]
    return [g_a + c_x * g_b, g_b + c_x * g_a]


def _euler(c: _Ctx, psi: fm.Dual, theta: fm.Dual, phi: fm.Dual) -> fm.Mat:
    z, o = c.zero, c.one
    ry = fm.rot_y(fm.cos(theta), fm.sin(theta), z, o)
    rx = fm.rot_x(fm.cos(psi), fm.sin(psi), z, o)
    return fm.matmul(fm.matmul(ry, rx), fm.rot_z(fm.cos(phi), fm.sin(phi), z, o))


def _lower(c: _Ctx, r_l: fm.Mat, r: fm.Mat, k: fm.Dual) -> tuple[list[fm.Dual], fm.Mat]:
    """The lower offset's direction R_L R_z(k) R_Y(p1) z and the housing's frame R_M."""
    # pin 3 along R_L R_z(k) y: the frame R_z(k + 90 deg) takes it to x
    rz = fm.rot_z(-fm.sin(k), fm.cos(k), c.zero, c.one)
    r_lz = fm.matmul(r_l, rz)
    w = fm.matvec(fm.transpose(r_lz), [r[0][2], r[1][2], r[2][2]])  # z' in pin 3's frame
    rho = fm.sqrt(w[1] * w[1] + w[2] * w[2])
    c1, s1 = w[2] / rho, -w[1] / rho
    f3z = fm.matvec(r_lz, [c.zero, w[1] / rho, w[2] / rho])
    b = fm.matmul(fm.rot_x(c1, s1, c.zero, c.one), fm.rot_y(rho, w[0], c.zero, c.one))
    r_m = fm.matmul(fm.matmul(r_lz, b), fm.transpose(rz))
    return f3z, r_m


def _solve_pins(
    gamma: float, q: np.ndarray, alpha_m: np.ndarray, beta_m: np.ndarray, tol: float = 1e-14
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pin angles (N,), (N,) whose sensed gravity gives the readings, and the inverse Jacobian
    (N, 2, 2) of the sensed sines by the pin angles there (Newton from the readings)."""
    n = len(alpha_m)
    c = _Ctx(n, 2)
    p = {name: c.const(q[i]) for i, name in enumerate(EXTENSION_NAMES)}
    gam = c.const(gamma)
    target = np.stack([np.sin(alpha_m), np.sin(beta_m)], axis=1)
    qa, qb = np.array(alpha_m, float), np.array(beta_m, float)
    for _ in range(30):
        r_l, _ = _pins(c, c.var(qa, 0), c.var(qb, 1), gam)
        v, jac = fm.stack(_sensed(c, r_l, gam, p))
        jinv = np.linalg.inv(jac)
        step = -np.einsum("nij,nj->ni", jinv, v - target)
        qa, qb = qa + step[:, 0], qb + step[:, 1]
        if np.max(np.abs(step), initial=0.0) < tol:
            break
    r_l, _ = _pins(c, c.var(qa, 0), c.var(qb, 1), gam)
    return qa, qb, np.linalg.inv(fm.stack(_sensed(c, r_l, gam, p))[1])


def _model(
    L0: float,
    gamma: float,
    q: np.ndarray,
    lvdt: np.ndarray,
    alpha_m: np.ndarray,
    beta_m: np.ndarray,
    poses: np.ndarray,
    groups: tuple[str, ...],
    lvdt_range: float,
) -> tuple[list[fm.Dual], fm.Dual]:
    """The measured position (3 Duals) and the predicted encoder reading (a Dual)."""
    n = len(lvdt)
    q = np.where(active_mask(groups), q, NOMINAL)
    c = _Ctx(n, _N_VARS)
    L0d, gam = c.var(L0, 0), c.var(gamma, 1)
    psi, theta, phi = c.var(poses[:, 3], 2), c.var(poses[:, 4], 3), c.var(poses[:, 5], 4)
    p = {name: c.var(q[i], 5 + i) for i, name in enumerate(EXTENSION_NAMES)}
    x = c.const(lvdt)
    if "lvdt" in groups:
        x = x * (1.0 + p["lvdt.scale"]) + p["lvdt.cubic"] * (lvdt**3 / lvdt_range**2)
    length = L0d + x
    if not {"ujoint", "encoder", "inclinometer"} & set(groups):
        a, b = c.const(alpha_m), c.const(beta_m)
        sa, ca, sb, cb = fm.sin(a), fm.cos(a), fm.sin(b), fm.cos(b)
        sg, cg = fm.sin(gam), fm.cos(gam)
        u = [
            sg * sb * ca - sg * cg * sa * (1.0 - cb),
            cg * cg * sa - sa - sa * cb * cg * cg - cg * sb * ca,
            cb * ca - cg * sb * sa,
        ]
        return [length * ui for ui in u], phi
    if "inclinometer" in groups:
        qa0, qb0, jinv = _solve_pins(gamma, q, alpha_m, beta_m)
        # one Newton step with every variable: the pin angles' exact first derivatives
        r_l0, _ = _pins(c, c.const(qa0), c.const(qb0), gam)
        f = _sensed(c, r_l0, gam, p)
        f = [f[0] - np.sin(alpha_m), f[1] - np.sin(beta_m)]
        qa = qa0 - (f[0] * jinv[:, 0, 0] + f[1] * jinv[:, 0, 1])
        qb = qb0 - (f[0] * jinv[:, 1, 0] + f[1] * jinv[:, 1, 1])
        qa.v, qb.v = qa0, qb0
    else:
        qa, qb = c.const(alpha_m), c.const(beta_m)
    r_l, f1z = _pins(c, qa, qb, gam)
    pos = [length * r_l[i][2] for i in range(3)]
    phi_pred = phi
    if "ujoint" in groups or "encoder" in groups:
        r = _euler(c, psi, theta, phi)
        f3z, r_m = _lower(c, r_l, r, p["encoder.lower_axis"])
        if "ujoint" in groups:
            d_u, d_l = p["ujoint.upper"], p["ujoint.lower"]
            pos = [pos[i] + d_u * f1z[i] + d_l * f3z[i] for i in range(3)]
        if "encoder" in groups:
            m = fm.matmul(fm.transpose(r_m), r)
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
    lvdt_range: float,
    jac: bool = True,
) -> DeviceErrors:
    """Pose errors (eq. 4 under the extended model) of measurements m against the computed poses
    (N, 6), with device parameters L0, gamma, the nominal geometry's `lvdt_range` and extension
    vector q (N_EXTENSION,); groups not in `groups` are left out whatever q holds."""
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    pos, phi_pred = _model(
        L0, gamma, np.asarray(q, float), m.lvdt, m.alpha, m.beta, poses, groups, lvdt_range
    )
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
    lvdt_range: float | None = None,
    tol: float = 1e-14,
    max_iter: int = 50,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The readings (lvdt, alpha_m, beta_m, phi_m), each (N,), that the extended device gives at
    the true poses (N, 6) of geometry g: the inverse of `device_errors` (errors zero to
    rounding). `lvdt_range` defaults to g's. Raises ValueError if it does not converge."""
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    q = np.where(active_mask(groups), np.asarray(q, dtype=float), NOMINAL)
    rng_ = g.lvdt_range if lvdt_range is None else lvdt_range
    n = len(poses)
    c = _Ctx(n, 0)
    p = {name: c.const(q[i]) for i, name in enumerate(EXTENSION_NAMES)}
    gam = c.const(g.gamma)
    r = _euler(c, c.const(poses[:, 3]), c.const(poses[:, 4]), c.const(poses[:, 5]))
    target = poses[:, :3].copy()
    for _ in range(max_iter):
        x, qa, qb = device_readings(g, target)
        r_l, f1z = _pins(c, c.const(qa), c.const(qb), gam)
        f3z, r_m = _lower(c, r_l, r, p["encoder.lower_axis"])
        off = np.zeros((n, 3))
        if "ujoint" in groups:
            off = q[_IDX["ujoint.upper"]] * fm.stack(f1z)[0]
            off = off + q[_IDX["ujoint.lower"]] * fm.stack(f3z)[0]
        new = poses[:, :3] - off
        done = np.max(np.abs(new - target), initial=0.0) < tol
        target = new
        if done:
            break
    else:
        raise ValueError("the extended device's readings did not converge")
    x, qa, qb = device_readings(g, target)
    r_l, _ = _pins(c, c.const(qa), c.const(qb), gam)
    _, r_m = _lower(c, r_l, r, p["encoder.lower_axis"])
    if "inclinometer" in groups:
        sa, sb = fm.stack(_sensed(c, r_l, gam, p))[0].T
        alpha_m, beta_m = np.arcsin(sa), np.arcsin(sb)
    else:
        alpha_m, beta_m = qa, qb
    m = x
    if "lvdt" in groups:
        s, k = q[_IDX["lvdt.scale"]], q[_IDX["lvdt.cubic"]]
        for _ in range(20):  # x = (1 + s) m + k m^3 / R^2 for m
            m = m - ((1 + s) * m + k * m**3 / rng_**2 - x) / ((1 + s) + 3 * k * m**2 / rng_**2)
    phi = poses[:, 5]
    if "encoder" in groups:
        mm = fm.matmul(fm.transpose(r_m), r)
        phi = np.arctan2(mm[1][0].v, mm[0][0].v)
    return m, alpha_m, beta_m, wrap_angle(phi)
