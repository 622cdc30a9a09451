"""The 56-parameter vector of a geometry: names, free/fixed flags, bounds.

Per chain (in order): B.x, B.y, B.z, A0.x, A0.y, A0.z, a.u, a.v, l; then device.L0 and
device.gamma. A rail direction has two parameters, coordinates in the plane tangent to a
reference direction a_ref: a = normalise(a_ref + u t1 + v t2) (a gnomonic chart, exact, no
small-angle approximation). Names look like `chain3.A0.y`; patterns such as `chain*.l` or
`chain2.B` select several.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import math
from collections.abc import Iterable, Sequence

import numpy as np

from calib.errors import InputError
from calib.geometry import N_CHAINS, Geometry
from calib.rotation import cross3

CHAIN_FIELDS = ("B.x", "B.y", "B.z", "A0.x", "A0.y", "A0.z", "a.u", "a.v", "l")
N_PER_CHAIN = len(CHAIN_FIELDS)
N_PARAMS = N_PER_CHAIN * N_CHAINS + 2
L0_INDEX = N_PARAMS - 2
GAMMA_INDEX = N_PARAMS - 1

PARAMETER_NAMES: tuple[str, ...] = tuple(
    f"chain{i + 1}.{f}" for i in range(N_CHAINS) for f in CHAIN_FIELDS
) + ("device.L0", "device.gamma")

# default half-widths of the bounds around the nominal, by kind (SI units)
DEFAULT_BOUND_WIDTH = {
    "B": 0.05,
    "A0": 0.10,
    "a": 0.15,
    "l": 0.05,
    "L0": 0.05,
    "gamma": math.radians(5),
}


def _kind(name: str) -> str:
    """'B', 'A0', 'a', 'l', 'L0' or 'gamma': the second part of a parameter name."""
    return name.split(".")[1]


def tangent_basis(a: np.ndarray) -> np.ndarray:
    """Orthonormal tangent vectors (6, 2, 3) of unit directions a (6, 3), deterministic."""
    t = np.empty((a.shape[0], 2, 3))
    helper = np.eye(3)[np.argmin(np.abs(a), axis=1)]
    t1 = cross3(a, helper)
    t[:, 0] = t1 / np.linalg.norm(t1, axis=1)[:, None]
    t[:, 1] = cross3(a, t[:, 0])
    return t


def match_names(patterns: Iterable[str], names: Sequence[str] = PARAMETER_NAMES) -> np.ndarray:
    """Boolean mask of the names selected by shell-style patterns (`chain*.l`, `chain2.B`, ...).

    A pattern also selects everything below it (`chain2.B` selects chain2.B.x/y/z). A pattern that
    selects nothing raises InputError.
    """
    mask = np.zeros(len(names), dtype=bool)
    for pat in patterns:
        pat = pat.strip()
        if not pat:
            continue
        hit = np.array(
            [fnmatch.fnmatchcase(n, pat) or fnmatch.fnmatchcase(n, pat + ".*") for n in names]
        )
        if not hit.any():
            raise InputError(
                "--fix", pat, "matches no parameter (names look like chain3.A0.y, device.L0)"
            )
        mask |= hit
    return mask


@dataclasses.dataclass(frozen=True, eq=False)
class ParameterSpace:
    """Maps parameter vectors to geometries around a reference geometry.

    `reference` fixes the tangent charts of the rail directions and the device's lvdt range, name
    and strokes (which are not identified). The vector of the reference itself has a.u = a.v = 0.
    """

    reference: Geometry
    basis: np.ndarray = dataclasses.field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "basis", tangent_basis(self.reference.a))

    @property
    def names(self) -> tuple[str, ...]:
        return PARAMETER_NAMES

    def to_vector(self, g: Geometry) -> np.ndarray:
        """The parameter vector (56,) of geometry g in this space's charts."""
        ref = self.reference.a
        cos = np.einsum("ci,ci->c", g.a, ref)
        if np.any(cos <= 1e-6):
            raise InputError(
                "<geometry>", "a", "rail direction more than 90 deg from the reference"
            )
        uv = np.einsum("ci,cki->ck", g.a, self.basis) / cos[:, None]
        per_chain = np.concatenate([g.B, g.A0, uv, g.l[:, None]], axis=1)
        return np.concatenate([per_chain.ravel(), [g.L0, g.gamma]])

    def rail_direction(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit rail directions (6, 3) of vector p and their derivatives (6, 3, 2) by (u, v)."""
        uv = p[:L0_INDEX].reshape(N_CHAINS, N_PER_CHAIN)[:, 6:8]
        w = self.reference.a + np.einsum("ck,cki->ci", uv, self.basis)
        norm = np.linalg.norm(w, axis=1)
        a = w / norm[:, None]
        proj = np.eye(3)[None] - a[:, :, None] * a[:, None, :]
        da = np.einsum("cij,ckj->cik", proj, self.basis) / norm[:, None, None]
        return a, da

    def to_geometry(self, p: np.ndarray) -> Geometry:
        """The geometry of parameter vector p (56,)."""
        p = np.asarray(p, dtype=float)
        if p.shape != (N_PARAMS,):
            raise ValueError(f"parameter vector must have shape ({N_PARAMS},), got {p.shape}")
        per_chain = p[:L0_INDEX].reshape(N_CHAINS, N_PER_CHAIN)
        a, _ = self.rail_direction(p)
        ref = self.reference
        return Geometry(
            B=per_chain[:, 0:3],
            A0=per_chain[:, 3:6],
            a=a,
            l=per_chain[:, 8],
            L0=float(p[L0_INDEX]),
            gamma=float(p[GAMMA_INDEX]),
            stroke=ref.stroke,
            name=ref.name,
            lvdt_range=ref.lvdt_range,
            source=ref.source,
        )

    def default_bounds(self, p0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds around p0, as lsqnonlin would be given: +/- a width per kind of parameter."""
        width = np.array([DEFAULT_BOUND_WIDTH[_kind(n)] for n in PARAMETER_NAMES])
        lo, hi = p0 - width, p0 + width
        lo[GAMMA_INDEX] = max(lo[GAMMA_INDEX], 1e-3)
        hi[GAMMA_INDEX] = min(hi[GAMMA_INDEX], math.pi - 1e-3)
        lo[L0_INDEX] = max(lo[L0_INDEX], 1e-3)
        return lo, hi


def units_of(name: str) -> str:
    """SI unit of a parameter: m for lengths, rad for rail chart coordinates and gamma."""
    return "rad" if name.endswith((".a.u", ".a.v")) or name == "device.gamma" else "m"
