"""Sensor models of the rig: how a true quantity becomes the number a sensor delivers.

Each model is a pure function of the true value, a random generator and its settings, with the
resolutions of the rig's sensor table: slider encoders at 4 um a count, a servo inclinometer whose
output is S sin(angle) + bias sampled by a 16-bit ADC over +/-5 V, a rotary encoder of 128000
counts a revolution (with `phi_noise`, rad, on the angle it measures before whole counts; 0 by
default: the encoder's own noise is below its 10 arcsec count), an LVDT panel meter showing 5 um
digits. `adc_bits` and `adc_range_v` are those of the inclinometer's ADC channels. `decode_*` are
the ideal inverse conversions used by synthetic campaigns, which have no drivers in between.

Not modelled here: counter wrap-around, frame timing, the ADC's integral non-linearity.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

G_INCLINOMETER = 10.0  # V per g of the LCF-2000 at +/-30 deg full scale (S = 5 V / sin 30 deg)


@dataclasses.dataclass(frozen=True)
class SensorModel:
    """Resolutions and noise of the rig's sensors (SI units)."""

    slider_count: float = 4e-6
    servo_error: float = 15e-6
    slider_jitter: float = 1.0e-6
    lvdt_digit: float = 5e-6
    lvdt_noise: float = 2e-6
    incl_scale: float = G_INCLINOMETER
    incl_bias: float = 0.0
    incl_noise_v: float = 100e-6
    adc_bits: int = 16
    adc_range_v: float = 5.0
    rotary_counts: int = 128000
    phi_noise: float = 0.0

    @property
    def adc_lsb(self) -> float:
        return 2.0 * self.adc_range_v / 2**self.adc_bits


def quantize(x: np.ndarray, step: float) -> np.ndarray:
    return np.round(np.asarray(x) / step) * step


def slider_reading(actual: np.ndarray, s: SensorModel, rng: np.random.Generator) -> np.ndarray:
    """Encoder reading of the actual slider positions: jitter, then whole counts."""
    return quantize(actual + rng.normal(0.0, s.slider_jitter, np.shape(actual)), s.slider_count)


def servo_position(command: np.ndarray, s: SensorModel, rng: np.random.Generator) -> np.ndarray:
    """Where a settled servo axis actually stands: the command plus its control error."""
    return command + rng.normal(0.0, s.servo_error, np.shape(command))


def lvdt_reading(length: np.ndarray, s: SensorModel, rng: np.random.Generator) -> np.ndarray:
    """Panel meter reading of the LVDT displacement, in its 5 um digits."""
    return quantize(length + rng.normal(0.0, s.lvdt_noise, np.shape(length)), s.lvdt_digit)


def adc_code(volts: np.ndarray | float, bits: int, range_v: float) -> np.ndarray | int:
    """Two's-complement code of an ADC of `bits` bits over +/-range_v: quantized, clipped at
    either end (an int for a number, an int64 array for an array)."""
    half = 1 << (bits - 1)
    lsb = 2.0 * range_v / (1 << bits)
    if isinstance(volts, int | float):
        return min(max(round(volts / lsb), -half), half - 1)
    return np.clip(np.round(np.asarray(volts) / lsb), -half, half - 1).astype(np.int64)


def inclinometer_code(
    angle: np.ndarray,
    s: SensorModel,
    rng: np.random.Generator,
    bias: np.ndarray | float | None = None,
    scale: np.ndarray | float | None = None,
) -> np.ndarray:
    """ADC code of an inclination: S sin(angle) + bias + noise, clipped and quantized; `bias`
    (V) and `scale` (S, V/g), one per angle, override the model's."""
    volts = (
        (s.incl_scale if scale is None else scale) * np.sin(angle)
        + (s.incl_bias if bias is None else bias)
        + rng.normal(0.0, s.incl_noise_v, np.shape(angle))
    )
    return np.asarray(adc_code(volts, s.adc_bits, s.adc_range_v), dtype=np.int64)


def decode_inclinometer(code: np.ndarray, s: SensorModel) -> np.ndarray:
    """Angle of an ADC code by the sine law, with the sensor's calibrated scale and bias."""
    return np.arcsin(
        np.clip((np.asarray(code) * s.adc_lsb - s.incl_bias) / s.incl_scale, -1.0, 1.0)
    )


def rotary_count(angle: np.ndarray, s: SensorModel, rng: np.random.Generator) -> np.ndarray:
    """Whole counts of the rotary encoder for an angle (no wrap: see the counter models)."""
    noisy = angle + rng.normal(0.0, s.phi_noise, np.shape(angle)) if s.phi_noise else angle
    return np.round(np.asarray(noisy) * s.rotary_counts / (2.0 * math.pi)).astype(np.int64)


def decode_rotary(count: np.ndarray, s: SensorModel) -> np.ndarray:
    return np.asarray(count) * (2.0 * math.pi / s.rotary_counts)
