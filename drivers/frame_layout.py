"""A DBC message's signals as bit fields of a 64-bit word: the vectorised decode of many frames of
one message at once, driven by the same DBC (`drivers.dbc`) as the drivers' per-frame decode.

`FrameLayout.of(message)` reads the message's signals (start bit, length, sign, scale, offset)
from its cantools definition; `decode(words)` takes the frames' payloads as little-endian uint64
words (`payload_words`) and returns every signal's raw value per frame (int64), and `scaled`
turns a raw array into what cantools' `decode` (with scaling) gives for that signal, with the
same floating-point operations. `encode(values)` packs one frame as cantools' `encode` does
(its own conversion of each value to raw), or says None for anything cantools would refuse or
that it does not pack itself (the caller then asks cantools, which decides). A message it
cannot lay out so (a big-endian, multiplexed, float, wider than 63 bits or valued-table signal,
or more than 8 bytes) has no layout (`of` returns None) and is decoded frame by frame.

Not modelled: the frames' length. A frame shorter than the message is not decoded here (cantools
refuses it: the caller takes it frame by frame); bytes beyond the message's length are ignored,
as cantools ignores them.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class Field:
    """One signal as a bit field: `start` bit (little-endian numbering), `length` bits, signed or
    not; its conversion `scale` and `offset` (None for the identity: the raw value)."""

    name: str
    start: int
    length: int
    signed: bool
    scale: float | int | None
    offset: float | int
    conversion: Any = dataclasses.field(default=None, compare=False, repr=False)
    minimum: float | None = None
    maximum: float | None = None


@dataclasses.dataclass(frozen=True)
class FrameLayout:
    """The bit fields of one message (see the module's docstring)."""

    name: str
    frame_id: int
    length: int  # bytes
    fields: dict[str, Field]

    @staticmethod
    def of(message: Any) -> FrameLayout | None:
        """The layout of a cantools message, or None when it has none (see the module's
        docstring)."""
        if message.length > 8 or getattr(message, "is_multiplexed", lambda: False)():
            return None
        fields: dict[str, Field] = {}
        for s in message.signals:
            conv = s.conversion
            if (
                s.byte_order != "little_endian"
                or conv.is_float
                or conv.choices
                or s.length > 63
                or s.start + s.length > 8 * message.length
            ):
                return None
            kind = type(conv).__name__
            if kind == "IdentityConversion":
                scale: float | int | None = None
            elif kind in ("LinearConversion", "LinearIntegerConversion"):
                scale = conv.scale
            else:
                return None
            fields[s.name] = Field(
                s.name,
                s.start,
                s.length,
                bool(s.is_signed),
                scale,
                conv.offset,
                conv,
                s.minimum,
                s.maximum,
            )
        return FrameLayout(message.name, int(message.frame_id), int(message.length), fields)

    def decode(self, words: np.ndarray) -> dict[str, np.ndarray]:
        """Every signal's raw value (int64) in each frame of `words` (uint64 payloads)."""
        words = np.asarray(words, dtype=np.uint64)
        if self.length < 8:
            words = words & np.uint64((1 << (8 * self.length)) - 1)
        out: dict[str, np.ndarray] = {}
        for f in self.fields.values():
            raw = ((words >> np.uint64(f.start)) & np.uint64((1 << f.length) - 1)).astype(np.int64)
            if f.signed:
                raw = np.where(raw >= (1 << (f.length - 1)), raw - (1 << f.length), raw)
            out[f.name] = raw
        return out

    def encode(self, values: Mapping[str, Any]) -> bytes | None:
        """The payload of one frame of these signal values (physical units), as cantools'
        `encode` makes it; None for values it would refuse (another set of signals, a value out
        of a signal's range or not a number) or that do not fit their field."""
        if len(values) != len(self.fields) or any(k not in self.fields for k in values):
            return None
        word = 0
        for f in self.fields.values():
            v = values[f.name]
            if not isinstance(v, int | float) or not math.isfinite(v):
                return None
            tol = abs(f.conversion.scale) * 1e-6
            if f.minimum is not None and v < f.minimum - tol:
                return None
            if f.maximum is not None and v > f.maximum + tol:
                return None
            raw = f.conversion.numeric_scaled_to_raw(v)
            if not isinstance(raw, int):
                return None
            lo, hi = (
                (-(1 << (f.length - 1)), (1 << (f.length - 1)) - 1)
                if f.signed
                else (0, (1 << f.length) - 1)
            )
            if not lo <= raw <= hi:
                return None
            word |= (raw & ((1 << f.length) - 1)) << f.start
        return word.to_bytes(self.length, "little")

    def scaled(self, name: str, raw: np.ndarray) -> np.ndarray:
        """What cantools' scaled decode gives for signal `name` of these raw values: the raw
        value (identity), else raw * scale + offset (in float64 for a float scale or offset)."""
        f = self.fields[name]
        if f.scale is None:
            return raw
        if isinstance(f.scale, int) and isinstance(f.offset, int):
            return raw * f.scale + f.offset
        return raw.astype(np.float64) * f.scale + f.offset


def payload_words(data: np.ndarray) -> np.ndarray:
    """Frames' payloads (an (n, 8) uint8 array, zero past each frame's length) as little-endian
    uint64 words."""
    data = np.ascontiguousarray(data, dtype=np.uint8)
    return data.view("<u8").reshape(len(data))
