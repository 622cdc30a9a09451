"""The LVDT panel meter's analog output, sampled by the ADC board (CH3 of the ADC frame): a
second, faster path to the LVDT length than the meter's serial line.

value = (volts - offset_v) / volts_per_m. A sample is invalid (DeviceFault) when the board
flags a fault, when the code sits at either end of the ADC's range (clipped), or when the length
lies beyond the LVDT's range (+/- range_m, 12.7 mm by default). Not modelled: the meter's output
filter, its non-linearity at the ends of the range.
"""

from __future__ import annotations

import can
import numpy as np

from drivers.base import DriverBase
from drivers.can_transport import source_time
from drivers.clock import Clock
from drivers.conversions import code_to_volts
from drivers.dbc import load_database
from drivers.frame_layout import FrameLayout
from drivers.settings import (
    ADC_BITS,
    CHANNEL,
    FINITE,
    LVDT_RANGE,
    RANGE_V,
    RATE,
    SIGNAL,
    STALE,
    STEP,
    Setting,
    nonzero,
    validated,
)
from drivers.stream import ChannelStream, channel_stream
from drivers.transport import Transport

LVDT_RANGE_M = 0.0127  # the HCA 500 LVDT: +/-0.5 in
DEFAULT_VOLTS_PER_M = 5.0 / LVDT_RANGE_M  # +/-5 V over the +/-12.7 mm of the LVDT


def beyond_range(value: float, range_m: float) -> str:
    """What a DeviceFault says of an LVDT length beyond the sensor's range."""
    return f"LVDT length {value * 1e3:+.3f} mm beyond its range of +/-{range_m * 1e3:g} mm"


SETTINGS = {
    "adc_bits": ADC_BITS,
    "range_v": RANGE_V,
    "volts_per_m": Setting(nonzero(), "the meter's analog output (V/m)"),
    "offset_v": FINITE,
    "rate_hz": RATE,
    "stale_periods": STALE,
    "max_step_m": STEP,
    "signal": SIGNAL,
    "channel": CHANNEL,
    "range_m": LVDT_RANGE,
}


class LvdtAnalog(DriverBase):
    """One channel, the LVDT displacement Lm in metres, from an ADC code."""

    @validated(SETTINGS)
    def __init__(
        self,
        name: str,
        transport: Transport,
        clock: Clock,
        *,
        adc_bits: int = 16,
        range_v: float = 5.0,
        volts_per_m: float = DEFAULT_VOLTS_PER_M,
        offset_v: float = 0.0,
        rate_hz: float = 1000.0,
        stale_periods: float = 5.0,
        max_step_m: float = 1e-3,
        signal: str = "CH3",
        channel: str = "lvdt_analog",
        range_m: float = LVDT_RANGE_M,
    ) -> None:
        super().__init__(
            name,
            (channel,),
            clock,
            period=1.0 / rate_hz,
            stale_periods=stale_periods,
            max_step=max_step_m,
            unit="m",
        )
        self.adc_bits, self.range_v = adc_bits, range_v
        self.volts_per_m, self.offset_v = volts_per_m, offset_v
        self.signal, self.channel, self.range_m = signal, channel, range_m
        self._spec = load_database().get_message_by_name("ADC_FRAME")
        self.transport = transport
        transport.subscribe([self._spec.frame_id], self)

    def frame_streams(
        self, ids: np.ndarray, words: np.ndarray, dlc: np.ndarray
    ) -> list[ChannelStream] | None:
        """The channel's samples in a recorded stream (`DriverBase.frame_streams`), converted as
        `on_frame` converts them."""
        layout = FrameLayout.of(self._spec)
        if layout is None:
            return None
        pos = np.flatnonzero(ids == self._spec.frame_id)
        sig = layout.decode(words[pos])
        code = sig[self.signal]
        half = 1 << (self.adc_bits - 1)
        volts = code * (2.0 * self.range_v / (1 << self.adc_bits))
        value = (volts - self.offset_v) / self.volts_per_m
        ok = (dlc[pos] >= layout.length) & (sig["FAULT"] == 0)
        ok &= (code > -half) & (code < half - 1) & (np.abs(value) <= self.range_m)
        return [channel_stream(self, self.channel, pos, value, code, sig["SEQ"], ok)]

    def on_frame(self, msg: can.Message, t_clock: float, t_host: float) -> None:
        try:
            sig = self._spec.decode(msg.data, scaling=False)
        except Exception as exc:
            self._parse_error(self.channel, f"{msg.data.hex()}: {exc}", t_clock, t_host)
            return
        code = int(sig[self.signal])
        half = 1 << (self.adc_bits - 1)
        fault = "ADC board fault" if sig["FAULT"] else None
        if code <= -half or code >= half - 1:
            fault = "LVDT analog output at the end of the ADC range"
        volts = code_to_volts(code, self.adc_bits, self.range_v)
        value = (volts - self.offset_v) / self.volts_per_m
        if fault is None and abs(value) > self.range_m:
            fault = beyond_range(value, self.range_m)
        self._sample(
            self.channel,
            value,
            code,
            t_clock,
            t_host,
            seq=int(sig["SEQ"]),
            fault=fault,
            t_source=source_time(msg, self.clock),
        )
