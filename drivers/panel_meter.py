"""The LVDT panel meter (PML1000-like) on a serial line: ASCII readings to metres.

The meter sends one line per update, `+03.215` (millimetres, sign always present, 5 um digits),
ended by CR LF. The driver is tolerant of what serial lines do: partial lines (the first after
opening, one cut by a disconnect), garbage bytes, missing terminators; each is counted as a parse
error and never becomes a reading.
"""

from __future__ import annotations

from drivers.base import DriverBase
from drivers.clock import Clock
from drivers.conversions import parse_panel_line
from drivers.serial_transport import SerialTransport

MAX_LINE = 64


class PanelMeter(DriverBase):
    """One channel, the LVDT displacement Lm in metres."""

    def __init__(
        self,
        name: str,
        transport: SerialTransport,
        clock: Clock,
        *,
        update_hz: float = 50.0,
        stale_periods: float = 5.0,
        channel: str = "lvdt",
        offset_m: float = 0.0,
        max_step_m: float = 2e-3,
    ) -> None:
        super().__init__(
            name,
            (channel,),
            clock,
            period=1.0 / update_hz,
            stale_periods=stale_periods,
            max_step=max_step_m,
            seq_bits=0,
        )
        self.channel = channel
        self.offset = offset_m
        self._buf = b""
        self._synced = False  # the first line after (re)opening may be partial
        self.transport = transport
        transport.subscribe(self)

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
        try:
            text = line.decode("ascii").strip()
            value = parse_panel_line(text)
        except (UnicodeDecodeError, ValueError):
            self._parse_error(self.channel, repr(line), t_clock, t_host)
            return
        self._sample(self.channel, value + self.offset, text, t_clock, t_host)

    def on_transport_down(self, detail: str, t_clock: float, t_host: float) -> None:
        self._buf, self._synced = b"", False
        super().on_transport_down(detail, t_clock, t_host)

    def on_transport_up(self, t_clock: float, t_host: float) -> None:
        self._buf, self._synced = b"", False
