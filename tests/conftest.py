"""Shared fixtures: the default rig and its variants, seeded synthetic campaigns."""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import signal

# A test run started in the background of a non-interactive shell inherits SIGINT ignored, and
# so would every command the tests start and interrupt: they test Ctrl-C, so it is restored.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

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
