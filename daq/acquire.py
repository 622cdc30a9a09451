"""Per-channel sample windows: what the runtime keeps of each channel's readings, the settle
test over a trailing window, and the statistics of an acquisition window.

Pure bookkeeping over `drivers.events.Reading`s (and `ReadingBlock`s, many valid readings of a
channel at once: the same as their readings one by one); times are clock seconds (the readings'
`t_source`, else `t_clock`). Not modelled: filtering or outlier rejection inside a window (a
window that saw a health event is judged by the fault policy instead).
"""

from __future__ import annotations

import collections
import dataclasses
import math
from collections.abc import Iterable, Mapping

import numpy as np

from drivers.events import Reading, ReadingBlock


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
    """The recent readings of one channel, kept for `keep_s` clock seconds (at least: a block
    goes once all of it is older)."""

    def __init__(self, keep_s: float) -> None:
        self.keep_s = keep_s
        # a Reading, or a ReadingBlock with bounds of its source times (earliest, latest)
        self.buf: collections.deque[Reading | tuple[ReadingBlock, float, float]] = (
            collections.deque()
        )
        # whether each item's times lie at or after every earlier item's (then the readings
        # since a time are found from the end)
        self.ordered = True
        self._latest = -math.inf

    def add(self, r: Reading) -> None:
        self.buf.append(r)
        t = reading_time(r)
        self._order(t, t)
        self._prune(t)

    def add_block(self, b: ReadingBlock) -> None:
        if not len(b):
            return
        lo, hi = b.bounds or (float(b.t_source.min()), float(b.t_source.max()))
        self.buf.append((b, lo, hi))
        self._order(lo, hi)
        self._prune(float(b.t_source[-1]))

    def _order(self, lo: float, hi: float) -> None:
        if not lo >= self._latest:
            self.ordered = False
        self._latest = max(self._latest, hi)

    def _recent(self, t0: float) -> list[Reading | tuple[ReadingBlock, float, float]]:
        """The items that may hold readings since `t0`, in order (every item when they are not
        ordered in time)."""
        if not self.ordered:
            return list(self.buf)
        out = []
        for item in reversed(self.buf):
            hi = item[2] if isinstance(item, tuple) else reading_time(item)
            if hi < t0:
                break
            out.append(item)
        out.reverse()
        return out

    def _prune(self, t: float) -> None:
        while self.buf:
            first = self.buf[0]
            latest = first[2] if isinstance(first, tuple) else reading_time(first)
            if latest >= t - self.keep_s:
                return
            self.buf.popleft()

    def since(self, t0: float) -> list[Reading]:
        out: list[Reading] = []
        for item in self._recent(t0):
            if isinstance(item, tuple):
                if item[2] >= t0:
                    out += [r for r in item[0].readings() if reading_time(r) >= t0]
            elif reading_time(item) >= t0:
                out.append(item)
        return out

    def columns(self, t0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Times, values and validity of the readings since `t0` (as `since`), as arrays."""
        ts: list[np.ndarray] = []
        vs: list[np.ndarray] = []
        oks: list[np.ndarray | None] = []  # None: every reading of the part is valid
        singles: list[Reading] = []

        def flush() -> None:
            if singles:
                ts.append(np.array([reading_time(r) for r in singles], dtype=float))
                vs.append(np.array([r.value for r in singles], dtype=float))
                oks.append(np.array([r.valid for r in singles], dtype=bool))
                singles.clear()

        for item in self._recent(t0):
            if isinstance(item, tuple):
                b, lo, hi = item
                if hi < t0:
                    continue
                flush()
                if lo >= t0:
                    ts.append(b.t_source)
                    vs.append(b.values)
                else:
                    m = b.t_source >= t0
                    ts.append(b.t_source[m])
                    vs.append(b.values[m])
                oks.append(None)
            elif reading_time(item) >= t0:
                singles.append(item)
        flush()
        if not ts:
            return np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool)
        t = ts[0] if len(ts) == 1 else np.concatenate(ts)
        v = vs[0] if len(vs) == 1 else np.concatenate(vs)
        if all(ok is None for ok in oks):
            return t, v, np.ones(len(t), dtype=bool)
        parts = [
            np.ones(len(x), dtype=bool) if ok is None else ok for x, ok in zip(ts, oks, strict=True)
        ]
        return t, v, np.concatenate(parts)

    def stats(self, t0: float, t1: float) -> ChannelStats:
        """`window_stats` of the readings taken in [t0, t1]."""
        t, v, ok = self.columns(t0)
        inside = t <= t1
        return _stats(v[inside & ok], int(np.count_nonzero(inside & ~ok)))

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
        t, v, ok = self.columns(now - window_s)
        if len(t) < 3 or not ok.all():
            return False
        if t[0] > now - 0.8 * window_s:
            return False  # the window is not covered yet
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
    return _stats(np.asarray(values, dtype=float), invalid)


def _stats(a: np.ndarray, invalid: int) -> ChannelStats:
    """The statistics of the valid values `a`, with `invalid` invalid ones."""
    if not a.size:
        return dataclasses.replace(ChannelStats.empty(), invalid=invalid)
    std = float(a.std(ddof=1)) if a.size > 1 else 0.0
    return ChannelStats(float(a.mean()), std, int(a.size), float(a.min()), float(a.max()), invalid)


def all_stable(
    windows: Mapping[str, ChannelWindow], now: float, window_s: float, tol: Mapping[str, float]
) -> bool:
    """Every channel named in `tol` is stable within its tolerance over the trailing window."""
    return all(windows[ch].stable(now, window_s, t) for ch, t in tol.items() if ch in windows)
