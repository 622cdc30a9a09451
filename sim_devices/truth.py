"""The true rig: the nominal geometry plus seeded manufacturing and assembly errors.

The default errors resemble what the paper's Table I shows before calibration: the robot's base
sits about 35 mm off in y (and a few mm in x, z) from where the nominal model puts it relative to
the device, the platform's joint pattern is turned by a quarter degree about z', and every other
parameter carries a random error of millimetre or milliradian size.

Only geometric errors live here (the identifier's 54 + 2 parameters); what the paper's model
cannot describe - U-joint offsets, what the inclinometer and the encoder really measure, sensor
non-linearities, the sliders' lead error and backlash, thermal drift, the legs' joint play and
compliance, the rails' bow - is in
`sim_devices.effects` (preset "paper": these errors and every effect).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from calib import Geometry
from calib.parameters import tangent_basis
from calib.rotation import rot_z


@dataclasses.dataclass(frozen=True)
class ErrorModel:
    """Sizes of the true rig's deviations from nominal (m, rad; sigmas are one std. deviation)."""

    base_offset: tuple[float, float, float] = (0.006, -0.035, 0.003)
    platform_twist: float = math.radians(0.27)
    sigma_B: float = 1.0e-3
    sigma_A0: float = 1.5e-3
    sigma_a: float = 3.0e-3
    sigma_l: float = 0.5e-3
    sigma_L0: float = 1.0e-3
    sigma_gamma: float = math.radians(0.1)

    @classmethod
    def none(cls) -> ErrorModel:
        """No errors at all: the true rig is the nominal one."""
        return cls((0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def true_geometry(nominal: Geometry, errors: ErrorModel, rng: np.random.Generator) -> Geometry:
    """A seeded true geometry: nominal plus systematic offsets and random errors."""
    B = rot_z(np.array(-errors.platform_twist)) @ nominal.B.T
    B = B.T + rng.normal(0.0, errors.sigma_B, (6, 3))
    A0 = nominal.A0 + np.asarray(errors.base_offset) + rng.normal(0.0, errors.sigma_A0, (6, 3))
    basis = tangent_basis(nominal.a)
    a = nominal.a + np.einsum("ck,cki->ci", rng.normal(0.0, errors.sigma_a, (6, 2)), basis)
    l = nominal.l + rng.normal(0.0, errors.sigma_l, 6)
    L0 = nominal.L0 + rng.normal(0.0, errors.sigma_L0)
    gamma = nominal.gamma + rng.normal(0.0, errors.sigma_gamma)
    return nominal.replace(B=B, A0=A0, a=a, l=l, L0=L0, gamma=gamma)
