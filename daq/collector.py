"""The cyclic garbage collector kept off the long-lived heap while a real-time loop runs.

A full pass of Python's cyclic collector over everything a command has built (modules, numpy,
scipy, cantools' database, the plan, the drivers) held the event loop for 50 to 65 ms at a
time in `daq run` and in `daq sim serve`: long enough for every channel of a 1 kHz rig to go
stale. `frozen()` moves what exists when it is entered into the collector's permanent
generation (`gc.freeze`), so that later passes look at what was made since; leaving it hands
those objects back to the collector. It does not disable the collector or change its
thresholds. Not nestable: the first exit thaws everything.
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def frozen() -> Iterator[None]:
    """What exists now is left out of the cyclic collector's passes until the block ends."""
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
