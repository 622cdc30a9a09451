"""Drivers by the name a rig file gives, from the entry-point group `hexdaq.drivers`.

Each entry point names a factory `f(name, transport, clock, **settings) -> Driver`. Other
distributions can add drivers for their own hardware by declaring entry points in that group.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any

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


def factory(name: str) -> Callable[..., Any]:
    """The factory of a driver; raises KeyError with the known names when there is none."""
    eps = available()
    if name not in eps:
        known = ", ".join(sorted(eps)) or "none installed"
        raise KeyError(f"unknown driver {name!r} (known: {known})")
    return eps[name].load()


def transport_kind(name: str) -> str:
    """'can' or 'serial': what kind of transport the named driver reads."""
    if name in TRANSPORT_KIND:
        return TRANSPORT_KIND[name]
    return str(getattr(factory(name), "transport_kind", "can"))
