"""A recorded stream's samples checked ahead, for the batch path of a replay: what a driver
(`drivers.base.DriverBase`) would make of each frame, computed once for the whole stream with
numpy, then taken a batch at a time with a few scalar checks instead of a call per frame.

`ChannelStream` holds one channel's samples of a whole recording, converted by its driver
(`frame_streams`), and for each whether it is *clean*: valid, with no health event, given that
the sample before it in the stream was taken clean - no fault or range problem (the driver
says), the sequence counter one on, a step within `max_step` of the previous value, the raw
value not stuck for `stuck_samples`. A batch of samples [a, b) can be taken whole (`take`) when
the driver's state is the one the stream assumes at a (`resumes`: the same last sequence number,
raw value, run of identical raws and last valid value, the channel ok) and every sample of the
batch is clean: the result is then what `DriverBase._sample` gives sample by sample, bit for bit
- the same counters, the same readings (as a `ReadingBlock`), no event. `evidence` does the same
for the source times a batch brings to a driver's silence check: None when a frame of the batch
would prove a channel stale (the batch then goes frame by frame).

Not modelled: anything but the sampled path. A batch with a fault, a gap, a stale channel or a
driver in another state goes frame by frame through the drivers' own `on_frame`, which decides.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from drivers.events import ReadingBlock


@dataclasses.dataclass(frozen=True)
class ChannelStream:
    """One channel's samples in a recorded stream (see the module's docstring)."""

    channel: str
    positions: np.ndarray  # the index of each sample's frame in the stream (increasing)
    values: np.ndarray  # float64, SI units
    raws: np.ndarray  # int64
    seqs: np.ndarray | None  # the frames' sequence numbers (None: the driver has none)
    same_raw: np.ndarray  # int64: identical raw values in a row before each sample
    dirty: np.ndarray  # int64, n + 1: how many of the first k samples are not clean
    extra: Mapping[str, np.ndarray] = dataclasses.field(default_factory=dict)
    # the same as lists, for scalar look-ups
    values_: list[float] = dataclasses.field(default_factory=list)
    raws_: list[int] = dataclasses.field(default_factory=list)
    seqs_: list[int] | None = None
    same_raw_: list[int] = dataclasses.field(default_factory=list)
    dirty_: list[int] = dataclasses.field(default_factory=list)
    extra_: dict[str, list[Any]] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "extra_", {k: v.tolist() for k, v in self.extra.items()})
        object.__setattr__(self, "values_", self.values.tolist())
        object.__setattr__(self, "raws_", self.raws.tolist())
        object.__setattr__(self, "seqs_", None if self.seqs is None else self.seqs.tolist())
        object.__setattr__(self, "same_raw_", self.same_raw.tolist())
        object.__setattr__(self, "dirty_", self.dirty.tolist())


def channel_stream(
    driver: Any,
    channel: str,
    positions: np.ndarray,
    values: np.ndarray,
    raws: np.ndarray,
    seqs: np.ndarray | None,
    ok: np.ndarray,
    extra: Mapping[str, np.ndarray] | None = None,
) -> ChannelStream:
    """The stream of `channel` from its converted samples; `ok`: the driver finds no fault and
    no range problem in the sample."""
    values = np.asarray(values, dtype=np.float64)
    raws = np.asarray(raws, dtype=np.int64)
    n = len(values)
    same = np.zeros(n, dtype=bool)
    same[1:] = raws[1:] == raws[:-1]
    idx = np.arange(n)
    last_reset = np.maximum.accumulate(np.where(same, 0, idx)) if n else idx
    same_raw = idx - last_reset
    clean = np.asarray(ok, dtype=bool).copy()
    if driver.stuck_samples:
        clean &= same_raw < driver.stuck_samples
    link = np.ones(max(n - 1, 0), dtype=bool)
    if seqs is not None and driver.seq_bits:
        seqs = np.asarray(seqs, dtype=np.int64)
        link &= (seqs[1:] - seqs[:-1]) % (1 << driver.seq_bits) == 1
    if driver.max_step is not None:
        link &= np.abs(values[1:] - values[:-1]) <= driver.max_step
    clean[1:] &= link
    dirty = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(~clean, out=dirty[1:])
    return ChannelStream(channel, positions, values, raws, seqs, same_raw, dirty, extra or {})


def resumes(driver: Any, s: ChannelStream, a: int, b: int) -> bool:
    """Whether samples [a, b) of `s` can be taken whole: the driver's state of the channel is
    the one the stream assumes before sample a, and every one of them is clean."""
    if s.dirty_[b] != s.dirty_[a]:
        return False
    h = driver._health[s.channel]
    if h.status not in ("ok", "starting") or h.suspect:
        return False
    if a == 0:
        return h.last_raw is None and h.last_good is None and h.last_seq is None
    k = a - 1
    if s.seqs_ is not None and driver.seq_bits and h.last_seq != s.seqs_[k]:
        return False
    if h.last_raw != s.raws_[k] or h.same_raw != s.same_raw_[k]:
        return False
    return driver.max_step is None or h.last_good == s.values_[k]


def take(
    driver: Any,
    s: ChannelStream,
    a: int,
    b: int,
    t_source: np.ndarray,
    t_clock: float,
    t_host: float,
    bounds: tuple[float, float] | None = None,
    clocks: np.ndarray | None = None,
    hosts: np.ndarray | None = None,
) -> None:
    """Samples [a, b) of `s`, which `resumes` allowed, into the driver: its counters and state
    as `_sample` leaves them, and its readings published as one block (`t_source`: the source
    time of each; `bounds`, when given, a time no later than any of them and one no earlier;
    `clocks`, `hosts`: each one's clock and wall time when they were not received together,
    `t_clock` and `t_host` then the last one's)."""
    n = b - a
    if n <= 0:
        return
    h = driver._health[s.channel]
    t_src = t_source
    samples0 = h.samples
    if h.first_source is None:
        h.first_source = h.window_start = float(t_src[0])
    ws, wn = h.window_start, h.window_samples
    assert ws is not None
    i = 0 if bounds is None or bounds[1] - ws >= 1.0 else n
    while i < n:
        over = t_src[i:] - ws >= 1.0
        j = int(over.argmax())
        if not over[j]:
            break
        j += i
        t = float(t_src[j])
        count = samples0 + j + 1
        h.window_rate = (count - wn) / (t - ws)
        ws, wn = t, count
        i = j + 1
    h.window_start, h.window_samples = ws, wn
    h.samples = samples0 + n
    last_source = float(t_src[-1])
    h.last_clock, h.last_source = t_clock, last_source
    h.status = "ok"
    k = b - 1
    if s.seqs_ is not None and driver.seq_bits:
        h.last_seq = s.seqs_[k]
    raw = s.raws_[k]
    h.same_raw, h.last_raw = s.same_raw_[k], raw
    if driver.max_step is not None and (a > 0 or n >= 2):
        h.consistent = 0
    last = s.values_[k]
    h.last_value = h.last_good = last
    h.valid_samples += n
    block = ReadingBlock(
        driver.name,
        s.channel,
        s.values[a:b],
        s.raws[a:b],
        t_clock,
        t_host,
        t_src,
        driver.unit,
        bounds,
        clocks,
        hosts,
    )
    driver._publish_block(block)


def evidence(
    driver: Any,
    spans: Mapping[str, tuple[ChannelStream, int, int]],
    ev: np.ndarray,
    start: int,
) -> tuple[float | None, float] | None:
    """What the frames [start, start + len(ev)) of the stream, whose source times are `ev`, do to
    the driver's silence check (`DriverBase.evidence`, called by the transport for each frame
    later than the driver's `next_deadline`), given that the driver takes its samples among them
    (`spans`: channel -> stream and samples [a, b)): its first evidence and next deadline after
    them, or None when one of them would prove a channel stale."""
    dl = driver.next_deadline
    first = driver._first_evidence
    if driver._watchdog is None:  # not open: evidence changes nothing but the deadline
        return first, (-math.inf if ev.size and float(ev.max()) > dl else dl)
    limit = driver.stale_limit
    watched = driver._watched()
    i = 0
    while i < len(ev):
        over = ev[i:] > dl
        j = int(over.argmax())
        if not over[j]:
            break
        j += i
        t = float(ev[j])
        if first is None:
            first = t
        bases = []
        for ch, h in watched:
            base = None
            span = spans.get(ch)
            if span is not None:
                s, a, b = span
                m = int(s.positions[a:b].searchsorted(start + j, side="right"))
                if m:
                    base = float(_source_of(s, a + m - 1, ev, start))
            if base is None:
                base = h.last_source if h.last_source is not None else first
            if t - base > limit:
                return None
            bases.append(base)
        dl = min(bases) + limit if bases else math.inf
        i = j + 1
    return first, dl


def _source_of(s: ChannelStream, k: int, ev: np.ndarray, start: int) -> float:
    """The source time of sample k of `s`, one of the frames whose times are `ev`."""
    return float(ev[int(s.positions[k]) - start])
