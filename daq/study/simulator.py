"""The simulated rig a study cell measures: a true rig drawn for an error preset, and what its
sensors record at given postures with the sensor noise scaled by a factor.

Everything here is the simulator's (`sim_devices`): the true geometry of a preset
(`true_geometry`), the servos, encoders, inclinometer, LVDT and rotary encoder at commanded
postures (`synthesize_at`). Nothing is re-modelled. The study never sees the true parameters: a
cell gets the measurements and validity flags only.

The package layout lets `daq` reach `sim_devices` through `daq/simulated.py` only, which has no
in-memory campaign for given postures; until it has, this module is the study's one way in and
reaches the simulator by module name. Move these three functions there and this module goes.

Noise scale: a factor on every random sensor error of the simulator's default `SensorModel`
(servo control error, encoder jitter, LVDT noise, inclinometer voltage noise, rotary noise);
resolutions (encoder counts, LVDT digit, ADC bits) are not scaled: they are properties of the
parts.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
from typing import Any

import numpy as np

from calib import Geometry, Measurements

# error presets of the simulator that exist today; a newer simulator names its own
BUILTIN_PRESETS = ("table1", "none")
NOISE_FIELDS = ("servo_error", "slider_jitter", "lvdt_noise", "incl_noise_v", "phi_noise")


@functools.cache
def _sim() -> Any:
    return importlib.import_module("sim_devices")


def _module(name: str) -> Any:
    return importlib.import_module(f"sim_devices.{name}")


def presets() -> tuple[str, ...]:
    """The error presets the simulator knows (`errors = "..."` of a rig file or a study)."""
    known = getattr(_sim(), "ERROR_PRESETS", None)
    return tuple(known) if known else BUILTIN_PRESETS


def _error_model(preset: str) -> Any:
    sim = _sim()
    if preset not in presets():
        raise ValueError(f"unknown error preset {preset!r}, expected one of {presets()}")
    if hasattr(sim, "error_model"):
        return sim.error_model(preset)
    return sim.ErrorModel() if preset == "table1" else sim.ErrorModel.none()


def true_rig(nominal: Geometry, preset: str, seed: int) -> Geometry:
    """The true geometry of a rig with the errors of `preset`, drawn from `seed`."""
    return _sim().true_geometry(nominal, _error_model(preset), np.random.default_rng(seed))


def sensors(noise: float) -> Any:
    """The simulator's default sensor model with its random errors scaled by `noise`."""
    base = _module("sensors").SensorModel()
    return dataclasses.replace(base, **{f: getattr(base, f) * noise for f in NOISE_FIELDS})


def measure(
    nominal: Geometry, truth: Geometry, poses: np.ndarray, seed: int, noise: float
) -> tuple[Measurements, np.ndarray]:
    """What the simulated rig records at the commanded `poses` (N, 6): the measurements and the
    valid flags (a posture whose true pose leaves the LVDT range is invalid)."""
    camp = _module("synth").synthesize_at(nominal, truth, poses, seed, sensors=sensors(noise))
    return camp.measurements, camp.valid
