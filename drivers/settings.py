"""Driver settings checked before a driver is built: every key a built-in driver accepts, its
type and its range, told as `KEY: what is wrong, expected what`.

A schema maps each key to a `Setting` (a check returning what is wrong, or None). `validated`
wraps a driver's factory so that it checks its keyword settings first: a bad value is refused
with `SettingsError` (a ValueError carrying the key) instead of dividing by zero later. What is
not checked here: settings that are consistent one by one but not with the rig (a counter width
the board does not have, a scale that does not match the sensor) - those show as wrong readings.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping
from typing import Any, ParamSpec, TypeVar

P = ParamSpec("P")
R = TypeVar("R")

Check = Callable[[Any], str | None]


class SettingsError(ValueError):
    """A driver setting that is unknown, of the wrong type or out of range. `key` is the setting
    (dotted for an entry of a table: `bias_v.alpha`), `problem` what is wrong and what was
    expected; `str()` is `KEY: PROBLEM`."""

    def __init__(self, key: str, problem: str) -> None:
        self.key, self.problem = key, problem
        super().__init__(f"{key}: {problem}")


@dataclasses.dataclass(frozen=True)
class Setting:
    """One accepted key: `check(value)` returns what is wrong with it, or None."""

    check: Check
    doc: str = ""


def _shown(v: Any) -> str:
    kind = {str: "a string", bool: "a boolean", list: "a list", dict: "a table"}.get(type(v))
    return f"{v!r} ({kind})" if kind and not isinstance(v, str) else repr(v)


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def number(*, gt: float | None = None, ge: float | None = None, le: float | None = None) -> Check:
    """A finite real number with optional bounds."""
    bounds = [f"{op} {x:g}" for op, x in ((">", gt), (">=", ge), ("<=", le)) if x is not None]
    expected = "a finite number" + (" " + " and ".join(bounds) if bounds else "")

    def check(v: Any) -> str | None:
        ok = _is_number(v) and math.isfinite(v)
        ok = ok and (gt is None or v > gt) and (ge is None or v >= ge) and (le is None or v <= le)
        return None if ok else f"got {_shown(v)}, expected {expected}"

    return check


def integer(lo: int, hi: int | None = None) -> Check:
    """An integer in lo..hi (hi None: no upper bound)."""
    expected = f"an integer in {lo}..{hi}" if hi is not None else f"an integer >= {lo}"

    def check(v: Any) -> str | None:
        ok = isinstance(v, int) and not isinstance(v, bool) and v >= lo and (hi is None or v <= hi)
        return None if ok else f"got {_shown(v)}, expected {expected}"

    return check


def one_of(*choices: Any) -> Check:
    expected = "one of " + ", ".join(repr(c) for c in choices)

    def check(v: Any) -> str | None:
        ok = not isinstance(v, bool) and v in choices
        return None if ok else f"got {_shown(v)}, expected {expected}"

    return check


def name() -> Check:
    """A non-empty string (a channel or signal name)."""

    def check(v: Any) -> str | None:
        ok = isinstance(v, str) and v.strip() != ""
        return None if ok else f"got {_shown(v)}, expected a non-empty string"

    return check


def numbers(item: Check, *, min_len: int = 1, max_len: int | None = None) -> Check:
    """A list of values that each pass `item`."""

    def check(v: Any) -> str | None:
        if not isinstance(v, list | tuple):
            return f"got {_shown(v)}, expected a list"
        if len(v) < min_len or (max_len is not None and len(v) > max_len):
            want = f"{min_len}..{max_len}" if max_len is not None else f"at least {min_len}"
            return f"got {len(v)} entries, expected {want}"
        for i, x in enumerate(v):
            problem = item(x)
            if problem:
                return f"entry {i + 1}: {problem}"
        return None

    return check


def names(*, min_len: int = 1, max_len: int | None = None) -> Check:
    """A list of distinct non-empty strings."""
    each = numbers(name(), min_len=min_len, max_len=max_len)

    def check(v: Any) -> str | None:
        problem = each(v)
        if problem is None and len(set(v)) != len(v):
            problem = "names repeat, expected distinct names"
        return problem

    return check


def per_channel(item: Check) -> Check:
    """One value for every channel, or a table of values by channel name (the driver checks
    that the names are its channels)."""

    def check(v: Any) -> str | None:
        if not isinstance(v, Mapping):
            return item(v)
        if not v:
            return "got an empty table, expected a value for each channel"
        for c, x in v.items():
            if not isinstance(c, str):
                return f"got channel name {c!r}, expected a string"
            problem = item(x)
            if problem:
                return f"{c}: {problem}"
        return None

    return check


def table_of(item: Check) -> Check:
    """A non-empty table of values by (string) name."""

    def check(v: Any) -> str | None:
        if not isinstance(v, Mapping):
            return f"got {_shown(v)}, expected a table"
        return per_channel(item)(v)

    return check


def nonzero() -> Check:
    """A finite number other than zero."""

    def check(v: Any) -> str | None:
        ok = _is_number(v) and math.isfinite(v) and v != 0
        return None if ok else f"got {_shown(v)}, expected a finite number other than 0"

    return check


def channels_match(key: str, table: Any, channels: tuple[str, ...]) -> None:
    """A per-channel table must name exactly the driver's channels (SettingsError otherwise)."""
    if not isinstance(table, Mapping):
        return
    unknown = sorted(set(table) - set(channels))
    if unknown:
        raise SettingsError(key, f"unknown channel {unknown[0]!r}, expected {', '.join(channels)}")
    missing = [c for c in channels if c not in table]
    if missing:
        raise SettingsError(key, f"no value for channel {missing[0]!r}")


def optional(inner: Check) -> Check:
    """None, or a value that passes `inner`."""

    def check(v: Any) -> str | None:
        return None if v is None else inner(v)

    return check


def check_values(schema: Mapping[str, Setting], settings: Mapping[str, Any]) -> None:
    """Raise SettingsError for the first unknown key or bad value of `settings`."""
    for key, value in settings.items():
        if key not in schema:
            known = ", ".join(sorted(schema))
            raise SettingsError(str(key), f"unknown setting, expected one of {known}")
        problem = schema[key].check(value)
        if problem:
            raise SettingsError(key, problem)


def validated(schema: Mapping[str, Setting]) -> Callable[[Callable[P, R]], Callable[P, R]]:
    """Decorate a driver factory: its keyword settings are checked against `schema` first."""

    def wrap(factory: Callable[P, R]) -> Callable[P, R]:
        @functools.wraps(factory)
        def checked(*args: P.args, **kwargs: P.kwargs) -> R:
            check_values(schema, kwargs)
            return factory(*args, **kwargs)

        checked.settings_schema = schema  # type: ignore[attr-defined]
        return checked

    return wrap


# -- shared settings ---------------------------------------------------------------------------
MAX_RATE_HZ = 100_000.0  # above any CAN board's frame rate (1 Mbit/s carries ~7800 frames/s)
RATE = Setting(number(gt=0, le=MAX_RATE_HZ), "samples a second (Hz)")
STALE = Setting(number(ge=1, le=1e6), "silence, in sample periods, after which a channel is stale")
STEP = Setting(number(gt=0), "largest plausible change between two samples (SI units)")
STUCK = Setting(integer(0), "identical raw values in a row that mean a stuck channel (0: never)")
ADC_BITS = Setting(integer(2, 16), "ADC resolution (bits; the frame carries 16)")
RANGE_V = Setting(number(gt=0), "ADC input range, +/- volts")
LVDT_RANGE = Setting(number(gt=0), "the LVDT's range, +/- metres: readings beyond are invalid")
FINITE = Setting(number(), "a finite number")
SIGNAL = Setting(one_of("CH1", "CH2", "CH3"), "the ADC frame's signal")
CHANNEL = Setting(name(), "the channel's name")
