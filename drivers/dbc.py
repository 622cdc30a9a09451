"""The one DBC file that defines every CAN frame of the rig, shared by drivers and simulator."""

from __future__ import annotations

import functools
from pathlib import Path

import cantools
from cantools.database.can import Database

DBC_PATH = Path(__file__).with_name("hexdaq.dbc")


@functools.cache
def load_database() -> Database:
    """The rig's frame database (parsed once per process; cantools databases are read-only here)."""
    return cantools.database.load_file(DBC_PATH, database_format="dbc")
