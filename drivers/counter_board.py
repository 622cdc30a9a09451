"""Incremental encoder counter boards (DS3002-like for the sliders, DS3001-like for the rotary
encoder): counts to metres or radians, unwrapping every wrap of the board's counter.

The board counts quadrature edges (4 per line) in a counter of `counter_bits` bits that wraps;
each channel's frame carries the raw counter, a sequence number and a fault bit. Not modelled:
index pulses and homing (the zero of each channel is a configured offset).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import can
import numpy as np

from drivers.base import DriverBase
from drivers.can_transport import source_time
from drivers.clock import Clock
from drivers.conversions import unwrap
from drivers.dbc import load_database
from drivers.frame_layout import FrameLayout
from drivers.settings import (
    CHANNEL,
    FINITE,
    RATE,
    STALE,
    STEP,
    Setting,
    SettingsError,
    integer,
    names,
    number,
    numbers,
    one_of,
    validated,
)
from drivers.stream import ChannelStream, channel_stream
from drivers.transport import Transport

_COUNTER = {
    "lines_per_rev": Setting(integer(1), "encoder lines a revolution"),
    "quadrature": Setting(one_of(1, 2, 4), "counts a line"),
    "counter_bits": Setting(integer(1, 32), "width of the board's counter (bits)"),
    "rate_hz": RATE,
    "stale_periods": STALE,
}
SLIDER_SETTINGS = {
    **_COUNTER,
    "lead_m": Setting(number(gt=0), "lead of the screw (m a revolution)"),
    "offsets_m": Setting(numbers(number(), max_len=6), "zero of each channel (m)"),
    "channels": Setting(names(max_len=6), "channel names, one a slider (at most 6)"),
    "max_step_m": STEP,
}
ROTARY_SETTINGS = {
    **_COUNTER,
    "offset_rad": FINITE,
    "channel": CHANNEL,
    "max_step_rad": STEP,
}


class CounterBoard(DriverBase):
    """Channels of a counter board; value = continuous count * scale + offset (SI units)."""

    def __init__(
        self,
        name: str,
        transport: Transport,
        clock: Clock,
        *,
        channels: Sequence[str],
        frames: Sequence[str],
        scale: float,
        offsets: Sequence[float] | None = None,
        counter_bits: int = 32,
        rate_hz: float = 1000.0,
        stale_periods: float = 5.0,
        max_step: float | None = None,
        unit: str,
    ) -> None:
        if len(frames) != len(channels):
            raise ValueError(f"{name}: {len(channels)} channels but {len(frames)} frames")
        if not 1 <= counter_bits <= 32:
            raise ValueError(f"{name}: counter_bits must lie in 1..32, got {counter_bits}")
        super().__init__(
            name,
            tuple(channels),
            clock,
            period=1.0 / rate_hz,
            stale_periods=stale_periods,
            max_step=max_step,
            unit=unit,
        )
        db = load_database()
        self._msgs = {
            db.get_message_by_name(f).frame_id: (ch, db.get_message_by_name(f))
            for ch, f in zip(channels, frames, strict=True)
        }
        self.scale = scale
        self.offsets = dict(zip(channels, offsets or [0.0] * len(channels), strict=True))
        self.counter_bits = counter_bits
        self._total: dict[str, int | None] = dict.fromkeys(channels)
        self._raw: dict[str, int | None] = dict.fromkeys(channels)
        self.transport = transport
        transport.subscribe(self._msgs.keys(), self)

    def frame_streams(
        self, ids: np.ndarray, words: np.ndarray, dlc: np.ndarray
    ) -> list[ChannelStream] | None:
        """Every channel's samples in a recorded stream (`DriverBase.frame_streams`): the
        unwrapped count as `on_frame` unwraps it, frame after frame from a fresh driver."""
        out = []
        span = 1 << self.counter_bits
        for fid, (ch, spec) in self._msgs.items():
            layout = FrameLayout.of(spec)
            if layout is None:
                return None
            pos = np.flatnonzero(ids == fid)
            sig = layout.decode(words[pos])
            raw = sig["COUNT"] % span
            delta = np.zeros(len(raw), dtype=np.int64)
            delta[1:] = (raw[1:] - raw[:-1]) % span
            delta[delta >= span // 2] -= span
            if len(raw):
                delta[0] = raw[0] - span if raw[0] >= span // 2 else raw[0]
            total = np.cumsum(delta)
            ok = (dlc[pos] >= layout.length) & (sig["FAULT"] == 0)
            values = total.astype(np.float64) * self.scale + self.offsets[ch]
            out.append(
                channel_stream(
                    self, ch, pos, values, raw, sig["SEQ"], ok, {"total": total, "raw": raw}
                )
            )
        return out

    def stream_resumes(self, s: ChannelStream, a: int) -> bool:
        if a == 0:
            return self._total[s.channel] is None and self._raw[s.channel] is None
        ch = s.channel
        return (
            self._total[ch] == s.extra_["total"][a - 1] and self._raw[ch] == s.extra_["raw"][a - 1]
        )

    def stream_taken(self, s: ChannelStream, k: int) -> None:
        self._total[s.channel] = s.extra_["total"][k]
        self._raw[s.channel] = s.extra_["raw"][k]

    def on_frame(self, msg: can.Message, t_clock: float, t_host: float) -> None:
        ch, spec = self._msgs[msg.arbitration_id]
        try:
            sig = spec.decode(msg.data, scaling=False)
        except Exception as exc:
            self._parse_error(ch, f"{msg.data.hex()}: {exc}", t_clock, t_host)
            return
        raw = int(sig["COUNT"]) % (1 << self.counter_bits)
        total = unwrap(self._total[ch], self._raw[ch], raw, self.counter_bits)
        self._total[ch], self._raw[ch] = total, raw
        fault = "board reports a counter fault" if sig["FAULT"] else None
        self._sample(
            ch,
            total * self.scale + self.offsets[ch],
            raw,
            t_clock,
            t_host,
            seq=int(sig["SEQ"]),
            fault=fault,
            t_source=source_time(msg, self.clock),
        )


@validated(SLIDER_SETTINGS)
def slider_encoders(
    name: str,
    transport: Transport,
    clock: Clock,
    *,
    lines_per_rev: int = 625,
    quadrature: int = 4,
    lead_m: float = 0.010,
    counter_bits: int = 32,
    rate_hz: float = 1000.0,
    offsets_m: Sequence[float] | None = None,
    channels: Sequence[str] | None = None,
    stale_periods: float = 5.0,
    max_step_m: float = 1e-3,
) -> CounterBoard:
    """The six slider channels: 625 lines x 4 = 2500 counts a revolution of a 10 mm lead screw,
    4 um a count."""
    chans = list(channels or [f"slider{i}" for i in range(1, 7)])
    if offsets_m is not None and len(offsets_m) != len(chans):
        raise SettingsError(
            "offsets_m",
            f"got {len(offsets_m)} entries for {len(chans)} channels, expected one each",
        )
    return CounterBoard(
        name,
        transport,
        clock,
        channels=chans,
        frames=[f"ENC_CH{i}" for i in range(1, len(chans) + 1)],
        scale=lead_m / (lines_per_rev * quadrature),
        offsets=offsets_m,
        counter_bits=counter_bits,
        rate_hz=rate_hz,
        stale_periods=stale_periods,
        max_step=max_step_m,
        unit="m",
    )


@validated(ROTARY_SETTINGS)
def rotary_encoder(
    name: str,
    transport: Transport,
    clock: Clock,
    *,
    lines_per_rev: int = 32000,
    quadrature: int = 4,
    counter_bits: int = 24,
    rate_hz: float = 1000.0,
    offset_rad: float = 0.0,
    channel: str = "phi",
    stale_periods: float = 5.0,
    max_step_rad: float = 0.01,
) -> CounterBoard:
    """The rotary encoder: 32000 lines x 4 = 128000 counts a revolution (10 arcsec) in a 24-bit
    counter that wraps after 131 revolutions."""
    return CounterBoard(
        name,
        transport,
        clock,
        channels=[channel],
        frames=["ROT_CH1"],
        scale=2.0 * math.pi / (lines_per_rev * quadrature),
        offsets=[offset_rad],
        counter_bits=counter_bits,
        rate_hz=rate_hz,
        stale_periods=stale_periods,
        max_step=max_step_rad,
        unit="rad",
    )
