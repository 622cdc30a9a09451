"""The one place where the runtime reaches into the simulated rig (`sim_devices`).

Everything else in `daq` works on run files and drivers and never sees the true geometry.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from calib import Geometry
from daq import collector
from daq.runfile import write_run
from daq.safe_write import remove_if_same, write_text


def synthesize_run(
    out: str | Path, nominal: Geometry, n_postures: int, seed: int, errors: str = "table1"
) -> dict:
    """Write a synthetic campaign of the simulated rig to `out`; returns a short summary.

    errors: an error preset of the simulator ("table1": a true rig with Table-I-like errors,
    "none": truth = nominal, "paper": table1's errors and every device-side effect).
    """
    from sim_devices import synthesize  # imported here: only simulated paths need it

    camp = synthesize(nominal, n_postures, seed, errors=errors)
    write_run(
        out,
        nominal,
        camp.measurements,
        camp.valid,
        truth=camp.truth,
        extra={"sim/pose_true": camp.pose_true},
        attrs={"source": "synth", "seed": seed, "sim_errors": errors},
    )
    return {"n_postures": n_postures, "n_valid": int(np.sum(camp.valid)), "seed": seed}


def fault_targets() -> tuple[dict[str, tuple[str, ...]], dict[str, int]]:
    """Which targets each fault kind of the simulator acts on, and each target's channel count."""
    from sim_devices.faults import CHANNELS, TARGETS_OF

    return dict(TARGETS_OF), dict(CHANNELS)


def true_rig(rig: Any) -> Geometry:
    """The true geometry of a rig file's simulator: the nominal with the geometric errors of its
    preset, drawn from its seed (every simulator of the same rig file builds the same one)."""
    from sim_devices import true_geometry

    s = rig.spec.sim
    model = rig_preset(rig).errors
    return true_geometry(rig.nominal, model, np.random.default_rng(s.seed))


def rig_preset(rig: Any) -> Any:
    """The geometric errors and the effects of a rig file's simulator: its `errors` preset with
    its `[sim.effects]` table applied."""
    from sim_devices.effects import from_table

    s = rig.spec.sim
    return from_table(s.errors, s.effects.table())


# -- studies: campaigns in memory (`daq.study`) ------------------------------------------------

STUDY_NOISE_FIELDS = ("servo_error", "slider_jitter", "lvdt_noise", "incl_noise_v", "phi_noise")


def error_presets() -> tuple[str, ...]:
    """The simulator's error presets (`errors = "..."` of a rig file or a study)."""
    from sim_devices.effects import PRESETS

    return tuple(PRESETS)


def effect_names() -> tuple[str, ...]:
    """The simulator's single effects, which an error setting may switch on or off."""
    from sim_devices.effects import EFFECTS

    return tuple(EFFECTS)


def error_setting(name: str, how: str, effects: tuple[str, ...]) -> tuple[Any, Any]:
    """(geometric error model, effects) of a preset, with `effects` switched off (`how` =
    "without"), or only those on ("only"), or as it is ("")."""
    from sim_devices.effects import preset

    if how == "without":
        p = preset(name, disable=effects)
    elif how == "only":
        p = preset(name, only=effects)
    else:
        p = preset(name)
    return p.errors, p.effects


def study_truth(nominal: Geometry, errors: Any, seed: int) -> Geometry:
    """The true geometry of a study cell's rig: `nominal` with the geometric `errors` (an
    error model of `error_setting`), drawn from `seed`."""
    from sim_devices import true_geometry

    return true_geometry(nominal, errors, np.random.default_rng(seed))


def study_sensors(noise: float) -> Any:
    """The simulator's default sensor model with its random errors scaled by `noise`."""
    import dataclasses

    from sim_devices.sensors import SensorModel

    base = SensorModel()
    return dataclasses.replace(base, **{f: getattr(base, f) * noise for f in STUDY_NOISE_FIELDS})


def study_measure(
    nominal: Geometry, truth: Geometry, effects: Any, poses: np.ndarray, seed: int, noise: float
) -> tuple[Any, np.ndarray]:
    """What the simulated rig records at the commanded `poses` (N, 6), visited in this order,
    with `effects`: the measurements and the valid flags."""
    from sim_devices.synth import synthesize_at

    camp = synthesize_at(nominal, truth, poses, seed, sensors=study_sensors(noise), effects=effects)
    return camp.measurements, camp.valid


def truth_text(rig: Any) -> str | None:
    """The true geometry TOML of a simulated rig (None for hardware), for `/sim/truth`."""
    return None if rig.spec.backend == "hardware" else true_rig(rig).dumps()


# -- the simulated rig behind a rig file --------------------------------------------------------


def _per_axis(value: Any, signals: dict[str, str], default: float) -> tuple[float, float]:
    """A per-channel inclinometer setting (one value, or a table by channel name) for the ADC's
    CH1 and CH2, by the signal each channel reads."""
    if not isinstance(value, dict):
        return (value, value)
    by_signal = {sig: value.get(ch, default) for ch, sig in signals.items()}
    return (by_signal.get("CH1", default), by_signal.get("CH2", default))


def sim_config(rig: Any) -> Any:
    """The simulator's configuration from a rig file's [sim] table and the settings of its
    drivers: the boards and sensors are built as the drivers expect them (counter widths and
    scales, the inclinometer's S, bias and ADC channels, the LVDT's analog output and its ADC
    channel), so that a changed setting changes the simulated device and its driver alike."""
    from sim_devices.faults import Fault
    from sim_devices.rig import Boards, Rates, SimConfig
    from sim_devices.sensors import SensorModel
    from sim_devices.servo import ServoParams

    s = rig.spec.sim
    dev = {d.driver: d.settings for d in rig.spec.devices.values()}
    enc, rot, inc, lva = (
        dev.get("ds3002-encoder", {}),
        dev.get("ds3001-rotary", {}),
        dev.get("ds2002-inclinometer", {}),
        dev.get("ds2002-lvdt-analog", {}),
    )
    b0, s0 = Boards(), SensorModel()
    signals = inc.get("signals", {"alpha": "CH1", "beta": "CH2"})
    boards = Boards(
        encoder_lines=enc.get("lines_per_rev", b0.encoder_lines),
        encoder_quadrature=enc.get("quadrature", b0.encoder_quadrature),
        lead_m=enc.get("lead_m", b0.lead_m),
        encoder_bits=enc.get("counter_bits", b0.encoder_bits),
        encoder_start_counts=s.encoder_start_counts,
        rotary_lines=rot.get("lines_per_rev", b0.rotary_lines),
        rotary_quadrature=rot.get("quadrature", b0.rotary_quadrature),
        rotary_bits=rot.get("counter_bits", b0.rotary_bits),
        rotary_start_counts=s.rotary_start_counts,
        incl_scale_v_per_g=_per_axis(
            inc.get("scale_v_per_g", s0.incl_scale), signals, s0.incl_scale
        ),
        incl_bias_v=_per_axis(inc.get("bias_v", 0.0), signals, 0.0),
        lvdt_analog_v_per_m=lva.get("volts_per_m", b0.lvdt_analog_v_per_m),
        lvdt_adc_bits=lva.get("adc_bits", b0.lvdt_adc_bits),
        lvdt_adc_range_v=lva.get("range_v", b0.lvdt_adc_range_v),
    )
    sensors = SensorModel(
        slider_jitter=s.noise.slider_jitter,
        servo_error=s.noise.servo_error,
        lvdt_noise=s.noise.lvdt_noise,
        incl_noise_v=s.noise.incl_noise_v,
        adc_bits=inc.get("adc_bits", s0.adc_bits),
        adc_range_v=inc.get("range_v", s0.adc_range_v),
        phi_noise=s.noise.phi_noise,
    )
    faults = tuple(Fault(**f.model_dump()) for f in s.faults)
    return SimConfig(
        seed=s.seed,
        rates=Rates(**s.rates.model_dump()),
        boards=boards,
        sensors=sensors,
        servo=ServoParams(control_error=s.noise.servo_error),
        faults=faults,
        u_joint_limit_deg=s.u_joint_limit_deg,
        effects=rig_preset(rig).effects,
    )


class InProcessSim:
    """A simulated rig running as a task of this process, on a python-can virtual bus."""

    def __init__(self, rig: Any, clock: Any, workdir: Path) -> None:
        from drivers.can_transport import CanTransport
        from sim_devices.pty_meter import PtyPort
        from sim_devices.rig import SimRig

        truth = true_rig(rig)
        self.rig = SimRig(rig.nominal, truth, sim_config(rig), clock)
        self.channel = f"hexdaq-sim-{os.getpid()}-{id(self)}"
        self.bus = CanTransport("sim-bus", {"interface": "virtual", "channel": self.channel}, clock)
        self.meter_link = workdir / "lvdt.pty"
        self.meter = PtyPort(self.meter_link)
        self.task: asyncio.Task[None] | None = None

    def endpoints(self) -> dict[str, Any]:
        return {
            "can": {"interface": "virtual", "channel": self.channel},
            "serial": str(self.meter_link),
        }

    async def start(self) -> None:
        from sim_devices.rig import BusPort, run_forever

        await self.bus.open()
        self.meter.open()
        self.task = asyncio.get_running_loop().create_task(
            run_forever(self.rig, BusPort(self.bus), self.meter)
        )

    def counts(self) -> dict[str, Any]:
        """What the simulator did so far, by its own counters: frames sent, servo commands
        received, bytes written on the meter's present pty, overtravels, and what faults and limits
        did (`SimRig.counts` as "what:key")."""
        rig = self.rig
        return {
            "t_rig": rig.t,
            "frames_sent": rig.frames_sent,
            "commands_received": rig.commands_received,
            "meter_bytes": self.meter.bytes_written,
            "overtravel": len(rig.overtravels),
            "faults": {f"{a}:{b}": n for (a, b), n in sorted(rig.counts.items())},
        }

    async def stop(self) -> None:
        if self.task is not None:
            self.task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self.task
        await self.bus.close()


async def serve(rig: Any, endpoints_path: Path, *, ready: asyncio.Event | None = None) -> None:
    """`daq sim serve`: the simulated rig in this process behind a socketcand hub on 127.0.0.1 and
    a pty, named in an endpoints file (JSON) written once both are up, removed on exit."""
    from drivers.clock import ScaledClock
    from sim_devices.pty_meter import PtyPort
    from sim_devices.rig import SimRig, run_forever
    from sim_devices.socketcand_hub import SocketcandHub

    s = rig.spec.sim
    clock = ScaledClock(s.speed)
    truth = true_rig(rig)
    sim = SimRig(rig.nominal, truth, sim_config(rig), clock)
    hub = SocketcandHub("127.0.0.1", 0)
    await hub.start()
    link = endpoints_path.with_name(endpoints_path.stem + ".lvdt.pty")
    meter = PtyPort(link)
    meter.open()
    doc = {
        "can": {
            "interface": "socketcand",
            "host": "127.0.0.1",
            "port": hub.port,
            "channel": "can0",
        },
        "serial": str(link.absolute()),
        "pid": os.getpid(),
        "speed": s.speed,
        "rig": str(rig.path),
    }
    written = write_text(endpoints_path, json.dumps(doc, indent=1))
    if ready is not None:
        ready.set()
    try:
        with collector.frozen():  # the rig is built: what exists now lives as long as it
            await run_forever(sim, hub, meter)
    finally:
        await hub.close()
        meter.close()
        remove_if_same(endpoints_path, written)
