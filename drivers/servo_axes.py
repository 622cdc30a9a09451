"""Servo axes on CAN: target position commands out, status (actual position, in-position, fault)
back. The driver's readings are the axes' reported actual positions; `in_position` says whether
every axis has settled on its target, from fresh status frames that echo the last command's
sequence number (so a status sent before the command arrived cannot count).

Not modelled here: trajectory generation (the sequencer plans, the servo controller moves), servo
tuning parameters.
"""

from __future__ import annotations

from collections.abc import Sequence

import can
import numpy as np

from drivers.base import DriverBase
from drivers.can_transport import source_time
from drivers.clock import Clock
from drivers.dbc import load_database
from drivers.frame_layout import FrameLayout
from drivers.settings import RATE, STALE, Setting, integer, validated
from drivers.stream import ChannelStream, channel_stream
from drivers.transport import Transport

SETTINGS = {
    "n_axes": Setting(integer(1, 6), "number of axes (the DBC has six)"),
    "status_hz": RATE,
    "stale_periods": STALE,
}


class ServoAxes(DriverBase):
    """Six (or `n_axes`) servo axes; channel axisK is the actual slider position in m."""

    @validated(SETTINGS)
    def __init__(
        self,
        name: str,
        transport: Transport,
        clock: Clock,
        *,
        n_axes: int = 6,
        status_hz: float = 100.0,
        stale_periods: float = 5.0,
    ) -> None:
        channels = tuple(f"axis{i}" for i in range(1, n_axes + 1))
        super().__init__(
            name, channels, clock, period=1.0 / status_hz, stale_periods=stale_periods, unit="m"
        )
        db = load_database()
        self._cmd = [db.get_message_by_name(f"SERVO_CMD{i}") for i in range(1, n_axes + 1)]
        self._cmd_layouts = [FrameLayout.of(m) for m in self._cmd]
        status = [db.get_message_by_name(f"SERVO_STATUS{i}") for i in range(1, n_axes + 1)]
        self._status = {m.frame_id: (ch, m) for ch, m in zip(channels, status, strict=True)}
        self._flags = {
            ch: {"in_position": False, "fault": False, "enabled": False, "cmd_seq": -1}
            for ch in channels
        }
        self._seq = 0
        self.targets: list[float] | None = None
        self.transport = transport
        transport.subscribe(self._status.keys(), self)

    def command(
        self, targets: Sequence[float], *, enable: bool = True, clear_fault: bool = False
    ) -> None:
        """Send every axis its target position (m)."""
        if len(targets) != len(self._cmd):
            raise ValueError(f"{self.name}: {len(self._cmd)} targets expected, got {len(targets)}")
        self._seq = (self._seq + 1) % 256
        for spec, layout, target in zip(self._cmd, self._cmd_layouts, targets, strict=True):
            values = {
                "TARGET": float(target),
                "ENABLE": int(enable),
                "CLEAR_FAULT": int(clear_fault),
                "SEQ": self._seq,
            }
            # packed from the DBC's layout; cantools for anything the layout leaves to it
            data = layout.encode(values) if layout is not None else None
            if data is None:
                data = spec.encode(values)
            self.transport.send(
                can.Message(arbitration_id=spec.frame_id, data=data, is_extended_id=False)
            )
        self.targets = [float(t) for t in targets]
        for f in self._flags.values():
            f["in_position"] = False  # until a status frame after this command says so

    def frame_streams(
        self, ids: np.ndarray, words: np.ndarray, dlc: np.ndarray
    ) -> list[ChannelStream] | None:
        """Every axis's status samples in a recorded stream (`DriverBase.frame_streams`), as
        `on_frame` decodes them; the flags of each frame are kept for `stream_taken`."""
        out = []
        for fid, (ch, spec) in self._status.items():
            layout = FrameLayout.of(spec)
            if layout is None:
                return None
            pos = np.flatnonzero(ids == fid)
            sig = layout.decode(words[pos])
            actual = np.asarray(layout.scaled("ACTUAL", sig["ACTUAL"]), dtype=np.float64)
            raw = np.rint(actual * 1e7).astype(np.int64)
            ok = (dlc[pos] >= layout.length) & (sig["FAULT"] == 0)
            flags = {k: sig[k] for k in ("IN_POSITION", "ENABLED", "CMD_SEQ")}
            out.append(channel_stream(self, ch, pos, actual, raw, sig["SEQ"], ok, flags))
        return out

    def stream_taken(self, s: ChannelStream, k: int) -> None:
        self._flags[s.channel].update(
            in_position=bool(s.extra_["IN_POSITION"][k]),
            fault=False,
            enabled=bool(s.extra_["ENABLED"][k]),
            cmd_seq=s.extra_["CMD_SEQ"][k],
        )

    def on_frame(self, msg: can.Message, t_clock: float, t_host: float) -> None:
        ch, spec = self._status[msg.arbitration_id]
        try:
            sig = spec.decode(msg.data)
        except Exception as exc:
            self._parse_error(ch, f"{msg.data.hex()}: {exc}", t_clock, t_host)
            return
        flags = self._flags[ch]
        flags.update(
            in_position=bool(sig["IN_POSITION"]),
            fault=bool(sig["FAULT"]),
            enabled=bool(sig["ENABLED"]),
            cmd_seq=int(sig["CMD_SEQ"]),
        )
        self._sample(
            ch,
            float(sig["ACTUAL"]),
            round(float(sig["ACTUAL"]) * 1e7),
            t_clock,
            t_host,
            seq=int(sig["SEQ"]),
            fault="servo axis fault" if flags["fault"] else None,
            t_source=source_time(msg, self.clock),
        )

    def in_position(self) -> bool:
        """True when every axis is enabled, fault-free, fresh and reports in position."""
        for ch in self.channels:
            r = self.latest(ch)
            f = self._flags[ch]
            if r is None or not r.valid or not f["in_position"] or f["fault"] or not f["enabled"]:
                return False
            if self.targets is not None and f["cmd_seq"] != self._seq:
                return False  # this status predates our last command
        return True

    def faults(self) -> list[str]:
        return [ch for ch, f in self._flags.items() if f["fault"]]
