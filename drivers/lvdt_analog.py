"""The LVDT panel meter's analog output, sampled by the ADC board (CH3 of the ADC frame): a
second, faster path to the LVDT length than the meter's serial line.

value = (volts - offset_v) / volts_per_m. Not modelled: the meter's output filter, its
non-linearity at the ends of the range.
"""

from __future__ import annotations

import can

from drivers.base import DriverBase
from drivers.can_transport import CanTransport
from drivers.clock import Clock
from drivers.conversions import code_to_volts
from drivers.dbc import load_database

DEFAULT_VOLTS_PER_M = 5.0 / 0.0127  # +/-5 V over the +/-12.7 mm of the LVDT


class LvdtAnalog(DriverBase):
    """One channel, the LVDT displacement Lm in metres, from an ADC code."""

    def __init__(
        self,
        name: str,
        transport: CanTransport,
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
    ) -> None:
        super().__init__(
            name,
            (channel,),
            clock,
            period=1.0 / rate_hz,
            stale_periods=stale_periods,
            max_step=max_step_m,
        )
        self.adc_bits, self.range_v = adc_bits, range_v
        self.volts_per_m, self.offset_v = volts_per_m, offset_v
        self.signal, self.channel = signal, channel
        self._spec = load_database().get_message_by_name("ADC_FRAME")
        self.transport = transport
        transport.subscribe([self._spec.frame_id], self)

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
        self._sample(self.channel, value, code, t_clock, t_host, seq=int(sig["SEQ"]), fault=fault)
