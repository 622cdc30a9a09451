"""Per-channel sample windows: what the runtime keeps of each channel's readings, the settle
test over a trailing window, and the statistics of an acquisition window.

Pure bookkeeping over `drivers.events.Reading`s; times are clock seconds (the readings'
`t_source`, else `t_clock`). Not modelled: filtering or outlier rejection inside a window (a
window that saw a health event is judged by the fault policy instead).
"""

from __future__ import annotations

import collections
import dataclasses
import math
from collections.abc import Iterable, Mapping

import numpy as np

from drivers.events import Reading


def reading_time(r: Reading) -> float:
    """The time a reading was taken at its source, in clock seconds."""
    return r.t_source if r.t_source is not None else r.t_clock


@dataclasses.dataclass(frozen=True)
class ChannelStats:
    """Statistics of one channel over an acquisition window (SI units)."""

    mean: float
    std: float
    count: int
    min: float
    max: float
    invalid: int

    @staticmethod
    def empty() -> ChannelStats:
        return ChannelStats(math.nan, math.nan, 0, math.nan, math.nan, 0)


class ChannelWindow:
    """The recent readings of one channel, kept for `keep_s` clock seconds."""

    def __init__(self, keep_s: float) -> None:
        self.keep_s = keep_s
        self.buf: collections.deque[Reading] = collections.deque()

    def add(self, r: Reading) -> None:
        self.buf.append(r)
        t = reading_time(r)
        while self.buf and reading_time(self.buf[0]) < t - self.keep_s:
            self.buf.popleft()

    def since(self, t0: float) -> list[Reading]:
        return [r for r in self.buf if reading_time(r) >= t0]

    def stable(self, now: float, window_s: float, tolerance: float) -> bool:
        """True if the channel has stopped moving: over [now - window_s, now] the straight line
        fitted to its readings changes by no more than `tolerance` across the window, the window
        is covered from its start, and no reading in it is invalid.

        The drift of a fitted line, not the peak-to-peak spread, is compared with the tolerance:
        sensor noise (an inclinometer's 10 urad, a counter's 4 um step) spreads the samples of
        a channel at rest, while a servo transient or a settling link shows as a trend. The
        fitted drift's own noise is about 3.5 sigma / sqrt(n) over n samples, well inside the
        default tolerances at the default rates.
        """
        rs = self.since(now - window_s)
        if len(rs) < 3 or any(not r.valid for r in rs):
            return False
        t = np.array([reading_time(r) for r in rs])
        if t[0] > now - 0.8 * window_s:
            return False  # the window is not covered yet
        v = np.array([r.value for r in rs])
        tc = t - t.mean()
        denom = float(tc @ tc)
        if denom <= 0.0:
            return False
        slope = float(tc @ (v - v.mean())) / denom
        return abs(slope) * window_s <= tolerance


def window_stats(readings: Iterable[Reading]) -> ChannelStats:
    """Mean, standard deviation, count, min and max of the valid readings; invalid ones counted."""
    values, invalid = [], 0
    for r in readings:
        if r.valid:
            values.append(r.value)
        else:
            invalid += 1
    if not values:
        return dataclasses.replace(ChannelStats.empty(), invalid=invalid)
    a = np.asarray(values, dtype=float)
    std = float(a.std(ddof=1)) if a.size > 1 else 0.0
    return ChannelStats(float(a.mean()), std, int(a.size), float(a.min()), float(a.max()), invalid)


def all_stable(
    windows: Mapping[str, ChannelWindow], now: float, window_s: float, tol: Mapping[str, float]
) -> bool:
    """Every channel named in `tol` is stable within its tolerance over the trailing window."""
    return all(windows[ch].stable(now, window_s, t) for ch, t in tol.items() if ch in windows)
