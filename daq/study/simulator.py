"""The simulated rig a study cell measures: a true rig drawn for an error preset, and what its
sensors record at given postures with the sensor noise scaled by a factor.

Everything here is the simulator's (`sim_devices`): the true geometry of a preset
(`true_geometry`), the servos, encoders, inclinometer, LVDT and rotary encoder at commanded
postures (`synthesize_at`). Nothing is re-modelled. The study never sees the true parameters: a
cell gets the measurements and validity flags only.

The package layout lets `daq` reach `sim_devices` through `daq/simulated.py` only: this module
asks it for the true rig and the measurements, and says what an error setting means.

Error settings: a preset's name (`table1`, `none`, and the presets of a simulator with effects,
such as `paper`), `PRESET without EFFECT,...` (the preset with those effects off) or
`PRESET only EFFECT,...` (the preset's geometric errors with only those effects on, at the
simulator's magnitudes); `parse_errors` checks one against what the simulator knows.

Noise scale: a factor on every random sensor error of the simulator's default `SensorModel`
(servo control error, encoder jitter, LVDT noise, inclinometer voltage noise, rotary noise);
resolutions (encoder counts, LVDT digit, ADC bits) are not scaled: they are properties of the
parts.
"""

from __future__ import annotations

import numpy as np

from calib import Geometry, Measurements
from daq import simulated


def presets() -> tuple[str, ...]:
    """The error presets the simulator knows (`errors = "..."` of a rig file or a study)."""
    return simulated.error_presets()


def effect_names() -> tuple[str, ...]:
    """The simulator's single effects that an error setting may switch on or off."""
    return simulated.effect_names()


def parse_errors(text: str) -> tuple[str, str, tuple[str, ...]]:
    """An error setting: `PRESET`, `PRESET without EFFECT,...` (those effects off) or
    `PRESET only EFFECT,...` (only those on) as (preset, "" / "without" / "only", effects).
    Raises ValueError naming what is unknown."""
    name, _, rest = text.strip().partition(" ")
    if name not in presets():
        raise ValueError(f"unknown error preset {name!r}, expected one of {', '.join(presets())}")
    if not rest.strip():
        return name, "", ()
    how, _, names = rest.strip().partition(" ")
    if how not in ("without", "only"):
        raise ValueError(
            f"expected PRESET, 'PRESET without EFFECT,...' or 'PRESET only EFFECT,...', "
            f"got {text!r}"
        )
    known = effect_names()
    effects = tuple(e.strip() for e in names.split(",") if e.strip())
    if not effects:
        raise ValueError(f"{how!r} names no effect")
    for e in effects:
        if e not in known:
            raise ValueError(f"unknown effect {e!r}, expected one of {', '.join(known)}")
    return name, how, effects


def true_rig(nominal: Geometry, errors: str, seed: int) -> Geometry:
    """The true geometry of a rig with the geometric errors of `errors`, drawn from `seed`."""
    model, _ = simulated.error_setting(*parse_errors(errors))
    return simulated.study_truth(nominal, model, seed)


def measure(
    nominal: Geometry, truth: Geometry, errors: str, poses: np.ndarray, seed: int, noise: float
) -> tuple[Measurements, np.ndarray]:
    """What the simulated rig records at the commanded `poses` (N, 6), visited in this order,
    with the effects of `errors`: the measurements and the valid flags (a posture whose true pose
    leaves the LVDT range is invalid)."""
    _, effects = simulated.error_setting(*parse_errors(errors))
    return simulated.study_measure(nominal, truth, effects, poses, seed, noise)
