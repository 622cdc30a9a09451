"""The biaxial servo inclinometer on the ADC board: code to volts to angle by the sine law.

The ADC frame carries two's-complement codes of CH1 (alpha), CH2 (beta) and CH3 (the LVDT panel
meter's analog output, not used here), a sequence number and fault / over-range bits. Each axis
has its own calibration: scale S (V/g) and bias (V). The linear decode is available only to show
how wrong it is. A sample is invalid (DeviceFault) when the board flags a fault or an over-range,
when its own code sits at either end of the ADC's range (clipped), or when its voltage is beyond
what the sine law allows. Not modelled: cross-axis sensitivity, temperature drift of the bias.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import can
import numpy as np

from drivers.base import DriverBase
from drivers.can_transport import source_time
from drivers.clock import Clock
from drivers.conversions import inclination_from_code, inclination_linear
from drivers.dbc import load_database
from drivers.frame_layout import FrameLayout
from drivers.settings import (
    ADC_BITS,
    RANGE_V,
    RATE,
    SIGNAL,
    STALE,
    STEP,
    STUCK,
    Setting,
    SettingsError,
    channels_match,
    number,
    one_of,
    per_channel,
    table_of,
    validated,
)
from drivers.stream import ChannelStream, channel_stream
from drivers.transport import Transport

SETTINGS = {
    "adc_bits": ADC_BITS,
    "range_v": RANGE_V,
    "scale_v_per_g": Setting(per_channel(number(gt=0)), "sensor scale S (V/g), or one per axis"),
    "bias_v": Setting(per_channel(number()), "sensor bias (V), or one per axis"),
    "law": Setting(one_of("sine", "linear"), "decode: the sine law, or the naive linear one"),
    "rate_hz": RATE,
    "stale_periods": STALE,
    "stuck_samples": STUCK,
    "max_step_rad": STEP,
    "signals": Setting(table_of(SIGNAL.check), "channel name -> ADC signal (CH1..CH3)"),
}


class Inclinometer(DriverBase):
    """Channels alpha and beta of a servo inclinometer read through a 16-bit ADC."""

    @validated(SETTINGS)
    def __init__(
        self,
        name: str,
        transport: Transport,
        clock: Clock,
        *,
        adc_bits: int = 16,
        range_v: float = 5.0,
        scale_v_per_g: Mapping[str, float] | float = 10.0,
        bias_v: Mapping[str, float] | float = 0.0,
        law: str = "sine",
        rate_hz: float = 1000.0,
        stale_periods: float = 5.0,
        stuck_samples: int = 200,
        max_step_rad: float = math.radians(0.5),
        signals: Mapping[str, str] | None = None,
    ) -> None:
        self.signals = dict(signals or {"alpha": "CH1", "beta": "CH2"})
        if len(set(self.signals.values())) != len(self.signals):
            raise SettingsError("signals", "two channels read the same signal, expected distinct")
        channels_match("scale_v_per_g", scale_v_per_g, tuple(self.signals))
        channels_match("bias_v", bias_v, tuple(self.signals))
        super().__init__(
            name,
            tuple(self.signals),
            clock,
            period=1.0 / rate_hz,
            stale_periods=stale_periods,
            stuck_samples=stuck_samples,
            max_step=max_step_rad,
            unit="rad",
        )
        self.adc_bits, self.range_v, self.law = adc_bits, range_v, law
        self.scale = {
            ch: scale_v_per_g[ch] if isinstance(scale_v_per_g, Mapping) else scale_v_per_g
            for ch in self.signals
        }
        self.bias = {
            ch: bias_v[ch] if isinstance(bias_v, Mapping) else bias_v for ch in self.signals
        }
        self._spec = load_database().get_message_by_name("ADC_FRAME")
        self.transport = transport
        transport.subscribe([self._spec.frame_id], self)

    def decode(self, ch: str, code: int) -> float:
        if self.law == "linear":
            return inclination_linear(
                code, bits=self.adc_bits, range_v=self.range_v, bias_v=self.bias[ch]
            )
        return inclination_from_code(
            code,
            bits=self.adc_bits,
            range_v=self.range_v,
            scale_v_per_g=self.scale[ch],
            bias_v=self.bias[ch],
        )

    def frame_streams(
        self, ids: np.ndarray, words: np.ndarray, dlc: np.ndarray
    ) -> list[ChannelStream] | None:
        """Both axes' samples in a recorded stream (`DriverBase.frame_streams`), decoded as
        `decode` decodes them (the sine law with `math.asin`, sample by sample)."""
        layout = FrameLayout.of(self._spec)
        if layout is None:
            return None
        pos = np.flatnonzero(ids == self._spec.frame_id)
        sig = layout.decode(words[pos])
        frame_ok = (dlc[pos] >= layout.length) & (sig["FAULT"] == 0) & (sig["OVERRANGE"] == 0)
        half = 1 << (self.adc_bits - 1)
        out = []
        for ch, signal in self.signals.items():
            code = sig[signal]
            volts = code * (2.0 * self.range_v / (1 << self.adc_bits))
            if self.law == "linear":
                full_scale = math.radians(30.0)
                angle = (volts - self.bias[ch]) / self.range_v * full_scale
                ok = frame_ok.copy()
            else:
                x = (volts - self.bias[ch]) / self.scale[ch]
                ok = frame_ok & (np.abs(x) <= 1.0)
                angle = np.array(
                    [math.asin(v) if abs(v) <= 1.0 else math.nan for v in x.tolist()],
                    dtype=np.float64,
                )
            ok &= (-half < code) & (code < half - 1)
            out.append(channel_stream(self, ch, pos, angle, code, sig["SEQ"], ok))
        return out

    def on_frame(self, msg: can.Message, t_clock: float, t_host: float) -> None:
        try:
            sig = self._spec.decode(msg.data, scaling=False)
        except Exception as exc:
            for ch in self.channels:
                self._parse_error(ch, f"{msg.data.hex()}: {exc}", t_clock, t_host)
            return
        fault = (
            "ADC board fault" if sig["FAULT"] else "ADC over-range" if sig["OVERRANGE"] else None
        )
        half = 1 << (self.adc_bits - 1)
        t_source = source_time(msg, self.clock)
        for ch, signal in self.signals.items():
            code = int(sig[signal])
            try:
                angle = self.decode(ch, code)
            except ValueError as exc:
                angle, fault_ch = math.nan, str(exc)
            else:
                fault_ch = fault
            if fault_ch is None and not -half < code < half - 1:
                fault_ch = "ADC over-range: the code sits at the end of the ADC's range"
            self._sample(
                ch,
                angle,
                code,
                t_clock,
                t_host,
                seq=int(sig["SEQ"]),
                fault=fault_ch,
                t_source=t_source,
            )
