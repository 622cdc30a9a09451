"""Pure conversions from raw sensor values to SI units (no I/O, no state beyond what is passed).

- Counters wrap at their configured width: `unwrap` turns successive raw values into a continuous
  count, assuming fewer than half a wrap between samples.
- The servo inclinometer's output is V = S sin(angle) + bias: `inclination_from_code` inverts it
  (the sine law); `inclination_linear` is the naive linear decode, kept to show its error.
- The panel meter sends ASCII lines; `parse_panel_line` accepts exactly one well-formed reading.
"""

from __future__ import annotations

import math
import re


def wrap(count: int, bits: int) -> int:
    """A counter's raw value: count modulo 2^bits."""
    return count % (1 << bits)


def unwrap(previous_total: int | None, previous_raw: int | None, raw: int, bits: int) -> int:
    """Continuous count after `raw`, given the previous continuous count and raw value.

    The first sample (previous None) is taken as it is, read as a signed value of `bits` bits so
    that a counter started near zero and moved backwards reads negative.
    """
    span = 1 << bits
    if previous_total is None or previous_raw is None:
        return raw - span if raw >= span // 2 else raw
    delta = (raw - previous_raw) % span
    if delta >= span // 2:
        delta -= span
    return previous_total + delta


def code_to_volts(code: int, bits: int, range_v: float) -> float:
    """Volts of a two's-complement ADC code over +/-range_v."""
    return code * (2.0 * range_v / (1 << bits))


def inclination_from_code(
    code: int,
    *,
    bits: int = 16,
    range_v: float = 5.0,
    scale_v_per_g: float = 10.0,
    bias_v: float = 0.0,
) -> float:
    """Angle (rad) of an inclinometer ADC code by the sine law V = S sin(angle) + bias.

    Raises ValueError when the voltage is beyond what any angle gives (|V - bias| > S).
    """
    s = (code_to_volts(code, bits, range_v) - bias_v) / scale_v_per_g
    if abs(s) > 1.0:
        raise ValueError(f"inclinometer voltage beyond +/-{scale_v_per_g} V of the sine law")
    return math.asin(s)


def inclination_linear(
    code: int,
    *,
    bits: int = 16,
    range_v: float = 5.0,
    full_scale_rad: float = math.radians(30.0),
    bias_v: float = 0.0,
) -> float:
    """The naive linear decode, angle = V / range * full scale: wrong by up to ~0.5 deg."""
    return (code_to_volts(code, bits, range_v) - bias_v) / range_v * full_scale_rad


_PANEL = re.compile(r"^([+-])(\d{1,3}\.\d{3})$")


def parse_panel_line(line: str, *, unit: float = 1e-3) -> float:
    """Metres from one panel meter line such as `+03.215` (mm, sign always present).

    Raises ValueError for anything else: a partial line, garbage, a missing sign.
    """
    m = _PANEL.match(line.strip())
    if not m:
        raise ValueError(f"not a panel meter reading: {line!r}")
    value = float(m.group(2)) * unit
    return -value if m.group(1) == "-" else value


def format_panel_line(metres: float, *, digit: float = 5e-6) -> str:
    """The line a panel meter shows for a length: millimetres, 3 decimals, in steps of `digit`."""
    mm = round(metres / digit) * digit * 1e3
    return f"{'-' if mm < 0 else '+'}{abs(mm):06.3f}\r\n"
