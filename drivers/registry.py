"""Drivers by the name a rig file gives, from the entry-point group `hexdaq.drivers`, and the
check of their settings.

Each entry point names a factory `f(name, transport, clock, **settings) -> Driver`. Other
distributions can add drivers for their own hardware by declaring entry points in that group; a
third-party factory may carry a `settings_schema` (see `drivers.settings`) or a
`check_settings(settings)` of its own, else only the names of its keyword parameters are checked.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from importlib.metadata import entry_points
from typing import Any

from drivers.settings import Setting, SettingsError, check_values

GROUP = "hexdaq.drivers"

# the transport kind each built-in driver needs; third-party drivers declare `transport_kind`
TRANSPORT_KIND = {
    "ds3002-encoder": "can",
    "ds3001-rotary": "can",
    "ds2002-inclinometer": "can",
    "can-servo-axes": "can",
    "ds2002-lvdt-analog": "can",
    "pml1000-lvdt": "serial",
}


def available() -> dict[str, Any]:
    """Entry points of the group, by name."""
    return {ep.name: ep for ep in entry_points(group=GROUP)}


def factory(name: str, eps: Mapping[str, Any] | None = None) -> Callable[..., Any]:
    """The factory of a driver (among `eps`, the entry points `available` gives: looked up when
    not given); raises KeyError with the known names when there is none."""
    eps = available() if eps is None else eps
    if name not in eps:
        known = ", ".join(sorted(eps)) or "none installed"
        raise KeyError(f"unknown driver {name!r} (known: {known})")
    return eps[name].load()


def transport_kind(name: str) -> str:
    """'can' or 'serial': what kind of transport the named driver reads."""
    if name in TRANSPORT_KIND:
        return TRANSPORT_KIND[name]
    return str(getattr(factory(name), "transport_kind", "can"))


def schema(driver: str, eps: Mapping[str, Any] | None = None) -> Mapping[str, Setting] | None:
    """The settings schema of a driver (None when its factory declares none)."""
    make = factory(driver, eps)
    found = getattr(make, "settings_schema", None)
    if found is None and inspect.isclass(make):
        found = getattr(make.__init__, "settings_schema", None)
    return found


def _keyword_names(make: Callable[..., Any]) -> set[str] | None:
    """Keyword-only parameter names of a factory (None when it takes **kwargs)."""
    params = inspect.signature(make).parameters.values()
    if any(p.kind is p.VAR_KEYWORD for p in params):
        return None
    return {p.name for p in params if p.kind is p.KEYWORD_ONLY}


def check_settings(
    driver: str, settings: Mapping[str, Any], eps: Mapping[str, Any] | None = None
) -> None:
    """Check a device's settings for the named driver without building it (`eps`: as for
    `factory`).

    Raises SettingsError (a ValueError; `.key`, `.problem`, and `str()` = "KEY: what is wrong,
    expected what") for an unknown key, a value of the wrong type, or a number out of range;
    KeyError for an unknown driver. Cross-key checks (a per-channel table naming other channels,
    `offsets_m` of another length than `channels`) are made when the driver is built.
    """
    if not isinstance(settings, Mapping):
        raise SettingsError("settings", f"got {settings!r}, expected a table")
    for key in settings:
        if not isinstance(key, str):
            raise SettingsError(str(key), "a setting's name must be a string")
    found = schema(driver, eps)
    if found is not None:
        check_values(found, settings)
        return
    make = factory(driver, eps)
    own = getattr(make, "check_settings", None)
    if callable(own):
        own(settings)
        return
    names = _keyword_names(make)
    if names is not None:
        for key in settings:
            if key not in names:
                raise SettingsError(
                    key, f"unknown setting, expected one of {', '.join(sorted(names))}"
                )
