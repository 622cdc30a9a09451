"""Conversions against known inputs: counter wraps, the inclinometer's sine law, panel lines."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.conversions import (
    code_to_volts,
    format_panel_line,
    inclination_from_code,
    inclination_linear,
    parse_panel_line,
    unwrap,
    wrap,
)


@pytest.mark.parametrize("bits", [24, 32])
def test_unwrap_across_many_wraps(bits: int) -> None:
    rng = np.random.default_rng(bits)
    span = 1 << bits
    start = span - 5000  # just below the first wrap
    steps = rng.integers(-(span // 8), span // 8, 4000)  # large moves both ways, < half a wrap each
    steps[:50] = 997  # go over the wrap early
    truth = start + np.cumsum(steps)
    assert truth.max() - truth.min() > 3 * span  # several wraps in both directions
    total = prev_raw = None
    first = None
    for t in truth:
        raw = wrap(int(t), bits)
        total = unwrap(total, prev_raw, raw, bits)
        prev_raw = raw
        if first is None:
            first = int(t) - total
        assert total + first == t


def test_first_sample_reads_signed() -> None:
    assert unwrap(None, None, (1 << 24) - 3, 24) == -3
    assert unwrap(None, None, 12, 24) == 12


def test_counts_to_metres_through_the_driver_scale() -> None:
    metres_per_count = 0.010 / (625 * 4)
    assert metres_per_count == pytest.approx(4e-6)
    raw = [wrap(c, 32) for c in (2**32 - 2, 2**32 - 1, 2**32, 2**32 + 25_000)]
    total = prev = None
    out = []
    for r in raw:
        total = unwrap(total, prev, r, 32)
        prev = r
        out.append(total * metres_per_count)
    np.testing.assert_allclose(np.diff(out), np.diff([-2, -1, 0, 25_000]) * 4e-6, atol=1e-15)


def test_sine_law_within_one_microradian() -> None:
    angles = np.linspace(-math.radians(30), math.radians(30), 2001)
    scale, bias = 10.0, 0.013
    # an exact voltage decodes to the angle (a 32-bit code leaves no quantization to speak of)
    errs = []
    for a in angles:
        volts = scale * math.sin(a) + bias
        code = round(volts / (2 * 10.0 / 2**32))
        got = inclination_from_code(code, bits=32, range_v=10.0, scale_v_per_g=scale, bias_v=bias)
        errs.append(abs(got - a))
    assert max(errs) < 1e-6
    # through the rig's 16-bit ADC over +/-5 V the error is half a step, 153 uV / (10 V cos 30 deg)
    errs16 = []
    for a in angles:
        code = round((scale * math.sin(a)) / (10.0 / 2**16))
        errs16.append(abs(inclination_from_code(code) - a))
    assert max(errs16) < 0.5 * 153e-6 / (10 * math.cos(math.radians(30))) + 1e-9


def test_linear_law_is_wrong_by_half_a_degree() -> None:
    angles = np.linspace(0, math.radians(30), 3001)
    errs = [abs(inclination_linear(round(10 * math.sin(a) / (10 / 2**16))) - a) for a in angles]
    worst = max(errs)
    assert math.radians(0.5) < worst < math.radians(0.6)  # ~0.54 deg near 17 deg
    assert math.degrees(angles[int(np.argmax(errs))]) == pytest.approx(17, abs=1.5)


def test_code_to_volts_and_range() -> None:
    assert code_to_volts(32767, 16, 5.0) == pytest.approx(5.0 - 10 / 2**16)
    assert code_to_volts(-32768, 16, 5.0) == -5.0
    with pytest.raises(ValueError, match="beyond"):
        inclination_from_code(32767, scale_v_per_g=4.0)


@pytest.mark.parametrize(
    ("line", "metres"),
    [("+03.215", 3.215e-3), ("-12.700", -12.7e-3), ("+00.005\r", 5e-6), ("  -0.010 ", -1e-5)],
)
def test_panel_lines(line: str, metres: float) -> None:
    assert parse_panel_line(line) == pytest.approx(metres, abs=1e-12)


@pytest.mark.parametrize(
    "line", ["03.215", "+03.2", "+03.215.1", "+0x.215", "", "+", "3.2 mm", "+1234.000"]
)
def test_broken_panel_lines(line: str) -> None:
    with pytest.raises(ValueError):
        parse_panel_line(line)


def test_panel_format_round_trip() -> None:
    for v in (-0.0127, -3.2151e-3, 0.0, 2.5e-6, 0.0126999):
        line = format_panel_line(v)
        assert line.endswith("\r\n")
        assert parse_panel_line(line) == pytest.approx(round(v / 5e-6) * 5e-6, abs=1e-12)
