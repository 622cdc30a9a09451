"""The LVDT panel meter (PML1000-like) on a serial line: ASCII readings to metres.

The meter sends one line per update, `+03.215` (millimetres, sign always present, 5 um digits),
ended by CR LF. The driver is tolerant of what serial lines do, and tells the kinds apart:

- a partial line (cut short, so the next reading follows it on the same line, or a line too
  short to be a reading): ParseError with `partial=True`, counted in `partial_lines`; a complete
  reading that follows it on the same line is still read;
- a garbled line (anything else): ParseError, counted in `parse_errors` (which counts partial
  lines too);
- the first line after opening, which usually is the tail of a line sent before we listened: it
  is skipped silently if it does not start with a sign.

A reading beyond the LVDT's range (+/- range_m, 12.7 mm by default) is never valid: DeviceFault.
None of these ever becomes a valid reading. Not modelled: the meter's other display modes and
units, its overload display.
"""

from __future__ import annotations

import re

from drivers.base import DriverBase
from drivers.clock import Clock
from drivers.conversions import parse_panel_line
from drivers.lvdt_analog import LVDT_RANGE_M, beyond_range
from drivers.settings import CHANNEL, FINITE, LVDT_RANGE, RATE, STALE, STEP, validated
from drivers.transport import Transport

MAX_LINE = 64
_PREFIX = re.compile(rb"^[+-]\d{0,3}(\.\d{0,3})?$")  # what a reading cut short looks like
_PIECES = re.compile(rb"(?<=.)(?=[+-])")  # a sign after the start: where a new reading begins

SETTINGS = {
    "update_hz": RATE,
    "stale_periods": STALE,
    "channel": CHANNEL,
    "offset_m": FINITE,
    "max_step_m": STEP,
    "range_m": LVDT_RANGE,
}


def _complete(piece: bytes) -> bool:
    try:
        parse_panel_line(piece.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        return False
    return True


def split_line(line: bytes) -> list[tuple[bytes, str]]:
    """The parts of one received line, each 'reading', 'partial' or 'garbled'.

    A line is split where a sign starts a new reading, but only if every piece before the last is
    a cut-short reading and the last is a reading or one cut short: so random bytes that happen
    to hold a sign stay one garbled line.
    """
    text = line.strip()
    if _complete(text):
        return [(text, "reading")]
    pieces = _PIECES.split(text)
    if len(pieces) > 1 and all(_PREFIX.match(p) for p in pieces[:-1]):
        last = pieces[-1]
        if _complete(last) or _PREFIX.match(last):
            kinds = [(p, "partial") for p in pieces[:-1]]
            return [*kinds, (last, "reading" if _complete(last) else "partial")]
    if _PREFIX.match(text):
        return [(text, "partial")]
    return [(text, "garbled")]


class PanelMeter(DriverBase):
    """One channel, the LVDT displacement Lm in metres."""

    @validated(SETTINGS)
    def __init__(
        self,
        name: str,
        transport: Transport,
        clock: Clock,
        *,
        update_hz: float = 50.0,
        stale_periods: float = 5.0,
        channel: str = "lvdt",
        offset_m: float = 0.0,
        max_step_m: float = 2e-3,
        range_m: float = LVDT_RANGE_M,
    ) -> None:
        super().__init__(
            name,
            (channel,),
            clock,
            period=1.0 / update_hz,
            stale_periods=stale_periods,
            max_step=max_step_m,
            seq_bits=0,
            unit="m",
        )
        self.channel = channel
        self.offset = offset_m
        self.range_m = range_m
        self._buf = b""
        self._synced = False  # the first line after (re)opening may be partial
        self.transport = transport
        transport.subscribe(None, self)

    def on_bytes(self, data: bytes, t_clock: float, t_host: float) -> None:
        self._buf += data
        while b"\n" in self._buf:
            line, self._buf = self._buf.split(b"\n", 1)
            if not self._synced:
                self._synced = True
                if not line.startswith((b"+", b"-")):
                    continue  # the tail of a line sent before we listened
            self._line(line, t_clock, t_host)
        if len(self._buf) > MAX_LINE:
            self._parse_error(self.channel, repr(self._buf[:MAX_LINE]), t_clock, t_host)
            self._buf = b""

    def _line(self, line: bytes, t_clock: float, t_host: float) -> None:
        for piece, kind in split_line(line):
            if kind != "reading":
                self._parse_error(
                    self.channel, repr(piece), t_clock, t_host, partial=kind == "partial"
                )
                continue
            text = piece.decode("ascii")
            value = parse_panel_line(text)
            fault = beyond_range(value, self.range_m) if abs(value) > self.range_m else None
            self._sample(self.channel, value + self.offset, text, t_clock, t_host, fault=fault)

    def on_transport_down(self, detail: str, t_clock: float, t_host: float) -> None:
        self._buf, self._synced = b"", False
        super().on_transport_down(detail, t_clock, t_host)

    def on_transport_up(self, t_clock: float, t_host: float) -> None:
        self._buf, self._synced = b"", False
        super().on_transport_up(t_clock, t_host)
