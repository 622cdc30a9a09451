"""Builders of nominal HexaSlide-type geometries from a handful of design figures.

The defaults reproduce the project's default rig (examples/hexaslide.toml). Other figures give the
variants used to show that nothing is tuned to the default: vertical rails, a shorter device link.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from calib.geometry import Geometry

DEFAULT_RAIL_AZIMUTHS_DEG = (-12.0, 12.0, 108.0, 132.0, 228.0, 252.0)
DEFAULT_JOINT_AZIMUTHS_DEG = (-40.0, 40.0, 80.0, 160.0, 200.0, 280.0)


def hexaslide(
    *,
    rail_azimuths_deg: Sequence[float] = DEFAULT_RAIL_AZIMUTHS_DEG,
    rail_radius: float = 0.62,
    rail_z: float = -0.145,
    rail_incline_deg: float = 30.0,
    joint_azimuths_deg: Sequence[float] = DEFAULT_JOINT_AZIMUTHS_DEG,
    joint_radius: float = 0.16,
    link_length: float = 0.690,
    stroke: tuple[float, float] = (0.0, 0.30),
    L0: float = 0.520,
    gamma_deg: float = 90.0,
    name: str = "HexaSlide",
) -> Geometry:
    """A HexaSlide geometry: rails inclined `rail_incline_deg` below horizontal, pointing inward.

    Z points down (gravity), so "below horizontal" is a positive Z component; 90 deg gives
    vertical rails running downwards.
    """
    az = np.radians(np.asarray(rail_azimuths_deg, dtype=float))
    bz = np.radians(np.asarray(joint_azimuths_deg, dtype=float))
    inc = math.radians(rail_incline_deg)
    A0 = np.stack([rail_radius * np.cos(az), rail_radius * np.sin(az), np.full(6, rail_z)], axis=1)
    a = np.stack(
        [-math.cos(inc) * np.cos(az), -math.cos(inc) * np.sin(az), np.full(6, math.sin(inc))],
        axis=1,
    )
    B = np.stack([joint_radius * np.cos(bz), joint_radius * np.sin(bz), np.zeros(6)], axis=1)
    return Geometry(
        B=B,
        A0=A0,
        a=a,
        l=np.full(6, link_length),
        L0=L0,
        gamma=math.radians(gamma_deg),
        stroke=np.tile(np.asarray(stroke, dtype=float), (6, 1)),
        name=name,
    )


def home_pose(g: Geometry) -> np.ndarray:
    """The reference posture (0, 0, L0, 0, 0, 0): platform centred under the device, level."""
    return np.array([0.0, 0.0, g.L0, 0.0, 0.0, 0.0])
