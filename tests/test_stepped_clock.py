"""The stepped clock (drivers.stepped): simulated time that jumps when the loop only waits for a
timer, shared by the in-process rig, its drivers and the runtime."""

from __future__ import annotations

import asyncio
import time
import tomllib
from pathlib import Path

import pytest

from daq.rig_runtime import connect, rig_clock, run_loop
from daq.rigfile import rig_from_dict
from drivers.connect import call_in_thread
from drivers.stepped import SteppedClock, SteppedLoop

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def stepped_rig(**sim: object):
    doc = tomllib.loads((EXAMPLES / "rig.toml").read_text())
    doc["sim"].update({"speed": "max", **sim})
    return rig_from_dict(doc, EXAMPLES / "rig.toml", EXAMPLES)


def run_stepped(main):
    with asyncio.Runner(loop_factory=SteppedLoop) as runner:
        return runner.run(main)


def test_time_jumps_to_the_next_timer_and_keeps_order() -> None:
    async def main() -> tuple[list[tuple[float, str]], float]:
        clock = SteppedClock()
        seen: list[tuple[float, str]] = []

        async def sleeper(dt: float, name: str) -> None:
            await clock.sleep(dt)
            seen.append((clock.now(), name))

        wall = time.monotonic()
        await asyncio.gather(sleeper(3600.0, "hour"), sleeper(0.25, "quarter"), sleeper(60, "min"))
        return seen, time.monotonic() - wall

    seen, wall = run_stepped(main())
    assert seen == [(0.25, "quarter"), (60.0, "min"), (3600.0, "hour")]
    assert wall < 0.5  # an hour of clock time took no hour


def test_a_thread_answer_is_awaited_in_real_time_not_timed_out() -> None:
    """While a thread works, the time follows real time: a 5 s timeout does not fire just because
    nothing else was scheduled, and the clock moved by about the thread's real duration."""

    async def main() -> tuple[str, float]:
        clock = SteppedClock()

        def slow() -> str:
            time.sleep(0.2)
            return "done"

        got = await call_in_thread(slow, name="test-slow", timeout=5.0, discard=lambda r: None)
        return got, clock.now()

    got, t = run_stepped(main())
    assert got == "done"
    assert 0.15 <= t < 1.0  # the thread slept 0.2 s from before the first wait


def test_speed_max_needs_the_in_process_simulator() -> None:
    from calib import InputError

    doc = tomllib.loads((EXAMPLES / "rig.toml").read_text())
    doc["sim"]["speed"] = "max"
    doc["backend"] = "sim-process"
    with pytest.raises(InputError, match=r"sim\.speed: 'max' .* needs backend 'sim'"):
        rig_from_dict(doc, EXAMPLES / "rig.toml", EXAMPLES)


def test_rig_and_drivers_on_the_stepped_clock_are_deterministic() -> None:
    """Two runs of the same simulated rig for 3 s of clock time: the same frames, the same
    readings, at the same clock times, and no backlog given up."""

    async def main() -> dict:
        rig = stepped_rig(seed=7)
        clock = rig_clock(rig)
        assert isinstance(clock, SteppedClock)
        conn = await connect(rig, clock)
        try:
            await clock.sleep(3.0)
            sim = conn.sim.rig
            enc = conn.drivers["sliders"]
            inc = conn.drivers["inclinometer"]
            return {
                "frames": sim.frames_sent,
                "skipped": sim.skipped,
                "t": clock.now(),
                "enc": [(r.t_source, r.value) for r in (enc.latest(c) for c in enc.channels)],
                "inc": [(r.t_source, r.value) for r in (inc.latest(c) for c in inc.channels)],
                "rx": conn.transports["can"].frames_rx,
            }
        finally:
            await conn.close()

    first, second = run_stepped(main()), run_stepped(main())
    assert first == second
    assert first["skipped"] == 0.0
    # 3 s at 1 kHz: 6 encoders, the rotary encoder and the ADC each tick, 6 servo status at 100 Hz
    assert first["frames"] == pytest.approx(3000 * 8 + 300 * 6, abs=20)
    assert first["rx"] == first["frames"]


def test_run_loop_picks_the_stepped_loop_for_speed_max() -> None:
    async def kind() -> str:
        return type(asyncio.get_running_loop()).__name__

    assert run_loop(stepped_rig(), kind()) == "SteppedLoop"
    doc = tomllib.loads((EXAMPLES / "rig.toml").read_text())
    real = rig_from_dict(doc, EXAMPLES / "rig.toml", EXAMPLES)
    assert run_loop(real, kind()) != "SteppedLoop"
