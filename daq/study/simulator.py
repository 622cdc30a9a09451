"""The simulated rig a study cell measures: a true rig drawn for an error preset, and what its
sensors record at given postures with the sensor noise scaled by a factor.

Everything here is the simulator's (`sim_devices`): the true geometry of a preset
(`true_geometry`), the servos, encoders, inclinometer, LVDT and rotary encoder at commanded
postures (`synthesize_at`). Nothing is re-modelled. The study never sees the true parameters: a
cell gets the measurements and validity flags only.

The package layout lets `daq` reach `sim_devices` through `daq/simulated.py` only, which has no
in-memory campaign for given postures; until it has, this module is the study's one way in and
reaches the simulator by module name. Move these three functions there and this module goes.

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

import dataclasses
import functools
import importlib
from typing import Any

import numpy as np

from calib import Geometry, Measurements

# error presets of a simulator without effects; a newer one names its own
BUILTIN_PRESETS = ("table1", "none")
NOISE_FIELDS = ("servo_error", "slider_jitter", "lvdt_noise", "incl_noise_v", "phi_noise")


@functools.cache
def _sim() -> Any:
    return importlib.import_module("sim_devices")


def _module(name: str) -> Any:
    return importlib.import_module(f"sim_devices.{name}")


@functools.cache
def _effects() -> Any | None:
    """The simulator's effects (presets that switch single effects on and off), if it has them."""
    try:
        fx = _module("effects")
    except ImportError:
        return None
    return fx if hasattr(fx, "preset") and hasattr(fx, "PRESETS") else None


def presets() -> tuple[str, ...]:
    """The error presets the simulator knows (`errors = "..."` of a rig file or a study)."""
    fx = _effects()
    return tuple(fx.PRESETS) if fx is not None else BUILTIN_PRESETS


def effect_names() -> tuple[str, ...]:
    """The simulator's single effects that an error setting may switch on or off (none when the
    simulator has no effects)."""
    fx = _effects()
    return tuple(fx.EFFECTS) if fx is not None else ()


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
    if not known:
        raise ValueError(f"{how!r}: this simulator has no single effects to switch")
    effects = tuple(e.strip() for e in names.split(",") if e.strip())
    if not effects:
        raise ValueError(f"{how!r} names no effect")
    for e in effects:
        if e not in known:
            raise ValueError(f"unknown effect {e!r}, expected one of {', '.join(known)}")
    return name, how, effects


def _preset(text: str) -> tuple[Any, Any | None]:
    """(geometric error model, effects or None) of an error setting."""
    name, how, effects = parse_errors(text)
    fx = _effects()
    if fx is not None:
        if how == "without":
            p = fx.preset(name, disable=effects)
        elif how == "only":
            p = fx.preset(name, only=effects)
        else:
            p = fx.preset(name)
        return p.errors, p.effects
    sim = _sim()
    return (sim.ErrorModel() if name == "table1" else sim.ErrorModel.none()), None


def true_rig(nominal: Geometry, errors: str, seed: int) -> Geometry:
    """The true geometry of a rig with the geometric errors of `errors`, drawn from `seed`."""
    model, _ = _preset(errors)
    return _sim().true_geometry(nominal, model, np.random.default_rng(seed))


def sensors(noise: float) -> Any:
    """The simulator's default sensor model with its random errors scaled by `noise`."""
    base = _module("sensors").SensorModel()
    return dataclasses.replace(base, **{f: getattr(base, f) * noise for f in NOISE_FIELDS})


def measure(
    nominal: Geometry, truth: Geometry, errors: str, poses: np.ndarray, seed: int, noise: float
) -> tuple[Measurements, np.ndarray]:
    """What the simulated rig records at the commanded `poses` (N, 6), visited in this order,
    with the effects of `errors`: the measurements and the valid flags (a posture whose true pose
    leaves the LVDT range is invalid)."""
    _, effects = _preset(errors)
    kw = {"effects": effects} if effects is not None else {}
    camp = _module("synth").synthesize_at(nominal, truth, poses, seed, sensors=sensors(noise), **kw)
    return camp.measurements, camp.valid
