"""The batch path of a replay (`drivers.stream`, `drivers.replay_transport.StreamBatches`) gives
what the frame-by-frame path gives: the same readings, health events, counters and raw records,
on recorded streams with every kind of trouble in them (gaps, duplicates, faults, stuck and
jumping values, silences, short frames, frames without stamps); and the DBC's bit-field layout
decodes as cantools does.
"""

from __future__ import annotations

import asyncio
import dataclasses

import numpy as np
import pytest

from drivers.base import DriverBase
from drivers.counter_board import rotary_encoder, slider_encoders
from drivers.dbc import load_database
from drivers.frame_layout import FrameLayout, payload_words
from drivers.inclinometer import Inclinometer
from drivers.lvdt_analog import LvdtAnalog
from drivers.replay_transport import Recorded, ReplayCan, StreamBatches
from drivers.servo_axes import ServoAxes
from drivers.stepped import SteppedClock, SteppedLoop

OFFSET = 1.7e9  # the wall time at clock 0 of the recording


def test_the_layout_decodes_every_message_as_cantools() -> None:
    rng = np.random.default_rng(3)
    for m in load_database().messages:
        layout = FrameLayout.of(m)
        assert layout is not None, m.name
        data = rng.integers(0, 256, (300, 8), dtype=np.uint8)
        data[:, m.length :] = 0
        raw = layout.decode(payload_words(data))
        for k in range(len(data)):
            want = m.decode(bytes(data[k, : m.length]), decode_choices=False)
            for name, value in want.items():
                assert layout.scaled(name, raw[name][k : k + 1])[0] == value, (m.name, name)


def test_the_layout_encodes_every_message_as_cantools() -> None:
    rng = np.random.default_rng(5)
    for m in load_database().messages:
        layout = FrameLayout.of(m)
        assert layout is not None, m.name
        for _ in range(100):
            values = {}
            for sig in m.signals:
                lo, hi = sig.minimum, sig.maximum
                if sig.conversion.scale == 1 and sig.conversion.offset == 0:
                    values[sig.name] = int(rng.integers(int(lo), int(hi) + 1))
                else:
                    values[sig.name] = float(rng.uniform(lo, hi)) * float(rng.choice([1, 1e-3]))
            assert layout.encode(values) == m.encode(values), (m.name, values)
        # beyond a signal's range: left to cantools, which refuses it
        bad = {s.name: (s.maximum or 0) * 2 + 1 for s in m.signals}
        assert layout.encode(bad) is None


def _stream(seed: int, trouble: float, seconds: float = 0.8, start: float = 0.0) -> Recorded:
    """A recorded CAN stream of the rig's boards at 1 kHz (servo status at 100 Hz), received in
    batches of 1 to 8 ms, with trouble of every kind at random places (`trouble` scales how
    often); the first frame at clock time `start`."""
    rng = np.random.default_rng(seed)
    db = load_database()
    msgs = {m.name: m for m in db.messages}
    frames: list[tuple[float, int, bytes]] = []
    seq: dict[str, int] = {}
    count = {f"ENC_CH{i}": int(rng.integers(0, 2**32)) for i in range(1, 7)}
    count["ROT_CH1"] = int(rng.integers(0, 2**24))
    code = {"CH1": 1000, "CH2": -2000, "CH3": 300}
    actual = {i: 0.01 * i for i in range(1, 7)}
    silent: dict[str, float] = {}
    ticks = int(seconds * 1000)
    for k in range(ticks):
        t = start + k * 1e-3
        if rng.random() < 0.01 * trouble:  # a channel falls silent for a while
            silent[str(rng.choice([*count, "ADC_FRAME"]))] = t + float(rng.uniform(0.002, 0.03))
        for name in [*count, "ADC_FRAME"] + [f"SERVO_STATUS{i}" for i in range(1, 7)] * (
            k % 10 == 0
        ):
            if silent.get(name, -1.0) > t:
                continue
            s = seq.get(name, int(rng.integers(0, 256)))
            if rng.random() < 0.003 * trouble:
                s += 2  # a lost frame
            seq[name] = (s + 1) % 256
            if name in count:
                count[name] += (
                    int(rng.integers(-3, 4)) if rng.random() > 0.003 * trouble else 100000
                )
                bits = 24 if name == "ROT_CH1" else 32
                sig = {"COUNT": count[name] % (1 << bits), "SEQ": s % 256}
                sig["FAULT"] = int(rng.random() < 0.002 * trouble)
            elif name == "ADC_FRAME":
                stuck = 300 <= k < 560  # longer than the inclinometer's 200 samples
                for ch in code:
                    if not stuck:
                        code[ch] = int(np.clip(code[ch] + rng.integers(-20, 21), -32768, 32767))
                if rng.random() < 0.002 * trouble:
                    code["CH3"] = 32767  # at the end of the range
                sig = {**code, "SEQ": s % 256, "FAULT": int(rng.random() < 0.002 * trouble)}
                sig["OVERRANGE"] = int(rng.random() < 0.002 * trouble)
            else:
                i = int(name[-1])
                actual[i] += float(rng.normal(0, 1e-6))
                sig = {
                    "ACTUAL": actual[i],
                    "IN_POSITION": int(rng.random() < 0.5),
                    "FAULT": int(rng.random() < 0.005 * trouble),
                    "ENABLED": 1,
                    "MOVING": 0,
                    "SEQ": s % 256,
                    "CMD_SEQ": int(rng.integers(0, 256)),
                }
            data = msgs[name].encode(sig)
            if rng.random() < 0.001 * trouble:
                data = data[:3]  # cut short: a parse error
            frames.append((t + float(rng.uniform(0, 2e-4)), msgs[name].frame_id, data))
            if rng.random() < 0.002 * trouble:
                frames.append(frames[-1])  # the same frame twice
    # received in batches: every frame up to a delivery time, at that time
    t_clock, stamps = [], []
    at = 0.0
    for t, _, _ in frames:
        while at < t:
            at += float(rng.integers(1, 9)) * 1e-3
        t_clock.append(at)
        stamps.append(0.0 if rng.random() < 0.001 * trouble else OFFSET + t)
    return Recorded(
        t_clock=np.array(t_clock),
        t_host=np.array(t_clock) + OFFSET,
        data=[d for _, _, d in frames],
        ids=np.array([i for _, i, _ in frames]),
        stamps=np.array(stamps),
        extended=np.zeros(len(frames), dtype=bool),
    )


def _replay(recorded: Recorded, batches: bool, heard_gaps: bool = True, skip: bool = True) -> dict:
    """Everything the drivers did with the stream, on a stepped loop (`skip`: the watchdogs pass
    over the checks that cannot find a silence, where they do)."""
    out: dict = {}

    async def main() -> None:
        clock = SteppedClock(wall=(OFFSET, 1.0))
        bus = ReplayCan("can", recorded, clock)
        bus.heard_gaps = heard_gaps
        drivers = [
            slider_encoders("enc", bus, clock),
            rotary_encoder("rot", bus, clock),
            Inclinometer("inc", bus, clock),
            LvdtAnalog("lva", bus, clock),
            ServoAxes("servo", bus, clock),
        ]
        raw: list = []
        whole: list = []
        bus.taps.add(raw.append)
        bus.taps.add(whole.append, blocks=True)
        queues = [(d.subscribe(), d.subscribe(blocks=True), d.events()) for d in drivers]
        await bus.open()
        for d in drivers:
            await d.open()
        await asyncio.wait_for(bus.done.wait(), 60.0)
        await asyncio.sleep(0.05)
        for d in drivers:
            await d.close()
        await bus.close()
        for d, (readings, blocks, events) in zip(drivers, queues, strict=True):
            one = [readings.get_nowait() for _ in range(readings.qsize())]
            many = []
            for _ in range(blocks.qsize()):
                item = blocks.get_nowait()
                many += item.readings() if hasattr(item, "readings") else [item]
            assert sorted(many, key=lambda r: r.channel) == sorted(one, key=lambda r: r.channel)
            evs = [events.get_nowait() for _ in range(events.qsize())]
            out[d.name] = {
                # in order channel by channel (a batch hands a channel's readings together)
                "readings": {ch: [r for r in one if r.channel == ch] for ch in d.channels},
                # a silence the watchdog found is stamped with the host's wall time: left out
                "events": [
                    dataclasses.replace(e, t_host=0.0) if e.t_source is None else e for e in evs
                ],
                "health": d.health(),
                "latest": [d.latest(ch) for ch in d.channels],
            }
        expanded = [r for x in whole for r in (x.records() if hasattr(x, "records") else [x])]
        assert expanded == raw
        out["raw"] = raw
        out["batched"] = bus.batched
        out["runs"] = bus.runs
        out["checks"] = checks[0]

    mp = pytest.MonkeyPatch()
    checks = [0]
    check = DriverBase._check_stale

    def counted(self: DriverBase, now: float, late: float) -> None:
        checks[0] += 1
        check(self, now, late)

    mp.setattr(DriverBase, "_check_stale", counted)
    if not batches:
        mp.setattr(StreamBatches, "deliver", lambda self, *a: False)
    if not skip:
        mp.setattr(DriverBase, "_skip", lambda self, due: None)
    try:
        with asyncio.Runner(loop_factory=SteppedLoop) as runner:
            runner.run(main())
    finally:
        mp.undo()
    return out


@pytest.mark.parametrize(
    ("seed", "trouble", "batched"), [(1, 1.0, 0.1), (2, 1.0, 0.1), (3, 0.1, 0.3)]
)
def test_batches_give_what_frame_by_frame_gives(seed: int, trouble: float, batched: float) -> None:
    recorded = _stream(seed, trouble)
    fast, slow = _replay(recorded, True), _replay(recorded, False)
    assert slow["batched"] == 0
    assert fast["batched"] > batched * len(recorded)  # that much went the batch way
    kinds = {type(e).__name__ for d in slow.values() if isinstance(d, dict) for e in d["events"]}
    if trouble >= 1.0:  # the stream holds trouble of every kind
        assert {"SequenceGap", "DuplicateFrame", "DeviceFault", "Stale", "ParseError"} <= kinds
        assert {"StuckValue", "NoiseBurst", "Recovered"} <= kinds
    for name in slow:
        assert fast[name] == slow[name] or name in ("batched", "runs", "checks"), name


def test_watchdogs_that_pass_over_checks_find_the_same_silences() -> None:
    # a replay of a run recorded in real time: its gaps were not heard, the watchdogs measure
    # silences up to their own checks and pass over the checks that cannot find one
    recorded = _stream(4, 0.3, start=0.02)  # silent for 20 ms first: the watchdogs see it
    fast = _replay(recorded, True, heard_gaps=False)
    slow = _replay(recorded, False, heard_gaps=False, skip=False)
    stale = [e for d in slow.values() if isinstance(d, dict) for e in d["events"]]
    assert sum(type(e).__name__ == "Stale" and e.t_source is None for e in stale) >= 10
    assert fast["checks"] < slow["checks"] / 5  # most checks passed over
    assert fast["runs"] > 0  # between the checks, batches went in runs
    for name in slow:
        assert fast[name] == slow[name] or name in ("batched", "runs", "checks"), name


@pytest.mark.parametrize(("seed", "trouble"), [(5, 0.0), (7, 1.0)])
def test_runs_of_batches_give_what_frame_by_frame_gives(seed: int, trouble: float) -> None:
    # a replay of a run recorded in real time, whose watchdogs pass over their checks: the loop
    # has nothing else to do for long stretches, and the batches due in each go as one run
    recorded = _stream(seed, trouble)
    fast = _replay(recorded, True, heard_gaps=False)
    slow = _replay(recorded, False, heard_gaps=False)
    assert fast["runs"] >= 3
    if trouble == 0.0:  # (the ADC's stuck stretch goes frame by frame)
        assert fast["batched"] > 0.9 * len(recorded)
    for name in slow:
        assert fast[name] == slow[name] or name in ("batched", "runs", "checks"), name
