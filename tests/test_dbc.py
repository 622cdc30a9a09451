"""Every frame of the DBC round-trips through cantools, raw and scaled."""

from __future__ import annotations

import numpy as np

from drivers.dbc import load_database


def test_every_frame_round_trips() -> None:
    db = load_database()
    names = {m.name for m in db.messages}
    assert {"ENC_CH1", "ENC_CH6", "ROT_CH1", "ADC_FRAME", "SERVO_CMD1", "SERVO_STATUS6"} <= names
    assert len(db.messages) == 20
    rng = np.random.default_rng(0)
    for msg in db.messages:
        for extreme in ("min", "max", "random"):
            raw = {}
            for sig in msg.signals:
                lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
                hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
                raw[sig.name] = {
                    "min": lo,
                    "max": hi,
                    "random": int(rng.integers(lo, hi, endpoint=True)),
                }[extreme]
            data = msg.encode(raw, scaling=False)
            assert len(data) == msg.length
            assert msg.decode(data, scaling=False) == raw
            scaled = msg.decode(data)
            assert msg.decode(msg.encode(scaled)) == scaled


def test_ids_are_unique_and_standard() -> None:
    db = load_database()
    ids = [m.frame_id for m in db.messages]
    assert len(set(ids)) == len(ids) and max(ids) < 0x800
