"""Shared fixtures: the default rig and its variants, seeded synthetic campaigns."""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from pathlib import Path

import numpy as np
import pytest

from calib import Geometry, hexaslide

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "hexaslide.toml"

RIGS = {
    "default": lambda: hexaslide(),
    "vertical-rails": lambda: hexaslide(rail_incline_deg=90.0),
    "short-device-link": lambda: hexaslide(L0=0.45),
}


@pytest.fixture(scope="session")
def rig() -> Geometry:
    return Geometry.load(EXAMPLE)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
