"""The rig file (TOML): the devices with their drivers and settings, the transports, and for the
simulator the true rig's errors, noise, stream rates, speed and faults. Validated with pydantic;
every problem is told in one line naming the file and the key.

A campaign file may hold the same tables under `[rig]`-prefixed keys; `load_rig` accepts either.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from calib import Geometry, GeometryError, InputError
from calib.files import load_toml
from daq.schema import Strict, input_error

PositiveFloat = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegativeFloat = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]


class CanTransportSpec(Strict):
    kind: Literal["can"] = "can"
    interface: str = "virtual"
    channel: str = "hexdaq"
    host: str | None = None
    port: Annotated[int, Field(ge=1, le=65535)] | None = None
    options: dict[str, Any] = Field(default_factory=dict)

    def bus_config(self) -> dict[str, Any]:
        cfg: dict[str, Any] = {"interface": self.interface, "channel": self.channel, **self.options}
        if self.host is not None:
            cfg["host"] = self.host
        if self.port is not None:
            cfg["port"] = self.port
        if self.interface == "slcan":
            cfg.setdefault("sleep_after_open", 0)  # python-can sleeps 2 s by default
        return cfg


class SerialTransportSpec(Strict):
    kind: Literal["serial"] = "serial"
    port: str = "/dev/ttyUSB0"
    baudrate: Annotated[int, Field(gt=0)] = 9600


class DeviceSpec(Strict):
    driver: str
    transport: str
    settings: dict[str, Any] = Field(default_factory=dict)


class RatesSpec(Strict):
    tick_hz: Annotated[float, Field(gt=0.0, le=100_000.0, allow_inf_nan=False)] = 1000.0
    pose_hz: PositiveFloat = 250.0
    encoder_hz: PositiveFloat = 1000.0
    rotary_hz: PositiveFloat = 1000.0
    adc_hz: PositiveFloat = 1000.0
    servo_hz: PositiveFloat = 100.0
    meter_hz: PositiveFloat = 50.0

    @model_validator(mode="after")
    def _divides(self) -> RatesSpec:
        for name, hz in self.model_dump().items():
            if name == "tick_hz":
                continue
            k = self.tick_hz / hz
            if abs(k - round(k)) > 1e-9 or round(k) < 1:
                raise ValueError(
                    f"{name}: {hz:g} Hz must divide tick_hz = {self.tick_hz:g} Hz "
                    "(the simulator emits on whole ticks)"
                )
        return self


class NoiseSpec(Strict):
    """Noise of the simulated rig (SI units): encoder jitter (m), the servos' settled control
    error (sigma, m), LVDT noise (m), inclinometer output noise (V), and noise on the angle the
    rotary encoder measures (rad, none by default)."""

    slider_jitter: NonNegativeFloat = 1.0e-6
    servo_error: Annotated[float, Field(ge=0.0, le=1e-3, allow_inf_nan=False)] = 15e-6
    lvdt_noise: NonNegativeFloat = 2e-6
    incl_noise_v: NonNegativeFloat = 100e-6
    phi_noise: Annotated[float, Field(ge=0.0, le=0.1, allow_inf_nan=False)] = 0.0


class FaultSpec(Strict):
    kind: str  # one of the simulator's fault kinds (`daq.simulated.fault_targets`)
    target: Literal["encoder", "rotary", "adc", "servo", "meter", "bus"]
    channel: Annotated[int, Field(ge=0)] | None = None
    start: NonNegativeFloat = 0.0
    duration: Annotated[float, Field(gt=0.0)] = math.inf
    probability: Annotated[float, Field(gt=0.0, le=1.0)] = 1.0
    magnitude: Annotated[float, Field(allow_inf_nan=False)] = 0.0

    @model_validator(mode="after")
    def _applicable(self) -> FaultSpec:
        from daq.simulated import fault_targets

        targets_of, channels = fault_targets()
        if self.kind not in targets_of:
            raise ValueError(
                f"kind: unknown fault kind {self.kind!r} (one of: {', '.join(targets_of)})"
            )
        targets = targets_of[self.kind]
        if self.target not in targets:
            raise ValueError(
                f"target: a {self.kind} fault cannot act on {self.target!r} "
                f"(it acts on: {', '.join(targets)})"
            )
        n = channels[self.target]
        if self.channel is not None and self.channel >= n:
            raise ValueError(
                f"channel: {self.target} has "
                + (f"channels 0 to {n - 1}" if n else "no channels")
                + f", got {self.channel}"
            )
        if math.isnan(self.duration):
            raise ValueError("duration: must be a positive number of clock seconds or inf")
        if self.kind == "noise" and self.magnitude <= 0.0:
            raise ValueError("magnitude: a noise fault needs magnitude > 0 (SI units)")
        if self.kind == "offset" and self.magnitude == 0.0:
            raise ValueError("magnitude: an offset fault needs a magnitude other than 0 (SI units)")
        return self


Fraction = Annotated[float, Field(ge=-0.05, le=0.05, allow_inf_nan=False)]
SmallAngle = Annotated[float, Field(ge=-0.05, le=0.05, allow_inf_nan=False)]  # rad
Offset = Annotated[float, Field(ge=-5e-3, le=5e-3, allow_inf_nan=False)]  # m


class EffectSpec(Strict):
    """One effect of `[sim.effects]`: `enabled` (default: whether the `errors` preset has it),
    and its settings (default: the "paper" preset's magnitudes, `sim_devices.effects`)."""

    enabled: bool | None = None

    def settings(self) -> dict[str, Any]:
        """The keys given, as `sim_devices.effects.from_table` takes them."""
        return self.model_dump(exclude_none=True)


class UJointOffsetsSpec(EffectSpec):
    upper: Offset | None = None  # m, between pins 1 and 2 along their common normal
    lower: Offset | None = None  # m, between pins 3 and 4


class InclinometerMisalignmentSpec(EffectSpec):
    rotation: Annotated[list[SmallAngle], Field(min_length=3, max_length=3)] | None = (
        None  # rad, in the link frame
    )


class InclinometerCrossAxisSpec(EffectSpec):
    alpha_from_beta: Fraction | None = None
    beta_from_alpha: Fraction | None = None


class EncoderCouplingSpec(EffectSpec):
    # rad: the lower U joint's link-side pin from the link's y (pi / 2: the yokes in phase)
    lower_axis: Annotated[float, Field(ge=-math.pi, le=math.pi, allow_inf_nan=False)] | None = None


class LvdtNonlinearitySpec(EffectSpec):
    fraction: Annotated[float, Field(ge=0.0, le=0.05, allow_inf_nan=False)] | None = None


class LinkSagSpec(EffectSpec):
    mass_kg: Annotated[float, Field(ge=0.0, le=100.0, allow_inf_nan=False)] | None = None
    flexural_rigidity: Annotated[float, Field(gt=0.0, allow_inf_nan=False)] | None = None
    sensor_at: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] | None = None


class SliderLeadSpec(EffectSpec):
    scale: Annotated[list[Fraction], Field(min_length=6, max_length=6)] | None = None
    wobble: Annotated[float, Field(ge=0.0, le=1e-3, allow_inf_nan=False)] | None = None
    phase: Annotated[list[float], Field(min_length=6, max_length=6)] | None = None  # rad, per axis


class SliderBacklashSpec(EffectSpec):
    width: Annotated[float, Field(ge=0.0, le=1e-3, allow_inf_nan=False)] | None = None


class ThermalDriftSpec(EffectSpec):
    rate_k_per_h: Annotated[float, Field(ge=-20.0, le=20.0, allow_inf_nan=False)] | None = None
    robot_per_k: Annotated[float, Field(ge=0.0, le=1e-4, allow_inf_nan=False)] | None = None
    link_per_k: Annotated[float, Field(ge=0.0, le=1e-4, allow_inf_nan=False)] | None = None
    inclinometer_zero_per_k: SmallAngle | None = None  # rad per K


Mass = Annotated[float, Field(ge=0.0, le=100.0, allow_inf_nan=False)]  # kg
Stiffness = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]  # N/m
Lever = Annotated[float, Field(ge=-0.5, le=0.5, allow_inf_nan=False)]  # m


class PlatformLoadSpec(EffectSpec):
    platform_mass_kg: Mass | None = None
    device_mass_kg: Mass | None = None  # the device's share on the platform
    leg_mass_kg: Mass | None = None  # each leg; half on its S joint
    centre_of_mass: Annotated[list[Lever], Field(min_length=3, max_length=3)] | None = (
        None  # m from P, platform frame
    )


class JointClearanceSpec(PlatformLoadSpec):
    play: Annotated[float, Field(ge=0.0, le=1e-3, allow_inf_nan=False)] | None = None  # m a leg
    friction: Annotated[float, Field(gt=0.0, le=1e3, allow_inf_nan=False)] | None = None  # N


class LegComplianceSpec(PlatformLoadSpec):
    leg_stiffness: Stiffness | None = None
    axis_stiffness: Stiffness | None = None
    guide_stiffness: Stiffness | None = None


class RailStraightnessSpec(EffectSpec):
    bow: Annotated[list[Offset], Field(min_length=6, max_length=6)] | None = None  # m, per rail
    direction: Annotated[list[float], Field(min_length=6, max_length=6)] | None = None  # rad


class EffectsSpec(Strict):
    """`[sim.effects]`: per effect of the simulated rig (names: `sim_devices.effects.EFFECTS`),
    whether it acts and its settings, over the `errors` preset's."""

    u_joint_offsets: UJointOffsetsSpec | None = None
    inclinometer_axes: EffectSpec | None = None
    inclinometer_misalignment: InclinometerMisalignmentSpec | None = None
    inclinometer_cross_axis: InclinometerCrossAxisSpec | None = None
    encoder_coupling: EncoderCouplingSpec | None = None
    lvdt_nonlinearity: LvdtNonlinearitySpec | None = None
    link_sag: LinkSagSpec | None = None
    slider_lead: SliderLeadSpec | None = None
    slider_backlash: SliderBacklashSpec | None = None
    thermal_drift: ThermalDriftSpec | None = None
    joint_clearance: JointClearanceSpec | None = None
    leg_compliance: LegComplianceSpec | None = None
    rail_straightness: RailStraightnessSpec | None = None

    def table(self) -> dict[str, dict[str, Any]]:
        """The effects given, each with the keys given (`sim_devices.effects.from_table`)."""
        return {
            name: spec.settings()
            for name in type(self).model_fields
            if (spec := getattr(self, name)) is not None
        }


class SimSpec(Strict):
    seed: Annotated[int, Field(ge=0, le=2**63 - 1)] = 1
    speed: float | str = 1.0  # a factor of real time, or "max" (the stepped clock)
    # the true rig's errors: Table-I-like geometric errors ("table1"), none, or those with every
    # device-side and non-geometric effect of `sim_devices.effects` ("paper")
    errors: Literal["table1", "none", "paper"] = "table1"
    effects: EffectsSpec = Field(default_factory=EffectsSpec)
    rates: RatesSpec = Field(default_factory=RatesSpec)
    noise: NoiseSpec = Field(default_factory=NoiseSpec)
    encoder_start_counts: int = 0
    rotary_start_counts: int = 0
    # the device link's U joints: their tilt limit, deg (past it the rig overtravels)
    u_joint_limit_deg: Annotated[float, Field(gt=0.0, le=90.0, allow_inf_nan=False)] = 25.0
    faults: list[FaultSpec] = Field(default_factory=list)

    @field_validator("speed", mode="before")
    @classmethod
    def _speed(cls, v: Any) -> Any:
        if v == "max":
            return v
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ValueError(f"expected a factor of real time (a number) or 'max', got {v!r}")
        if not (math.isfinite(v) and 0.0 < v <= 1000.0):
            raise ValueError(f"expected a finite number in (0, 1000] or 'max', got {v!r}")
        return float(v)

    @property
    def stepped(self) -> bool:
        """Whether the simulation runs on the stepped clock (`speed = "max"`)."""
        return self.speed == "max"


class RigSpec(Strict):
    name: str = "rig"
    geometry: str
    backend: Literal["sim", "sim-process", "hardware"] = "sim"
    transports: dict[str, CanTransportSpec | SerialTransportSpec]
    devices: dict[str, DeviceSpec]
    sim: SimSpec = Field(default_factory=SimSpec)

    @field_validator("transports", mode="before")
    @classmethod
    def _kind(cls, v: Any) -> Any:
        if isinstance(v, dict):
            for name, t in v.items():
                if isinstance(t, dict) and t.get("kind") not in ("can", "serial"):
                    raise ValueError(
                        f"{name}: kind must be 'can' or 'serial', got {t.get('kind')!r}"
                    )
        return v

    @model_validator(mode="after")
    def _references(self) -> RigSpec:
        from drivers.registry import SettingsError, available, check_settings, transport_kind

        known = available()
        for name, dev in self.devices.items():
            if dev.driver not in known:
                raise ValueError(
                    f"devices.{name}.driver: unknown driver {dev.driver!r} "
                    f"(known: {', '.join(sorted(known))})"
                )
            if dev.transport not in self.transports:
                raise ValueError(f"devices.{name}.transport: no transport named {dev.transport!r}")
            want = transport_kind(dev.driver)
            if self.transports[dev.transport].kind != want:
                raise ValueError(
                    f"devices.{name}.transport: driver {dev.driver} needs a {want} transport"
                )
            try:
                check_settings(dev.driver, dev.settings)
            except SettingsError as exc:
                raise ValueError(f"devices.{name}.settings.{exc}") from None
        if self.sim.stepped and self.backend != "sim":
            raise ValueError(
                f"sim.speed: 'max' (the stepped clock) needs backend 'sim' (rig, drivers and "
                f"runtime in one process), not {self.backend!r}"
            )
        return self


class Rig:
    """A validated rig file with its geometry loaded."""

    def __init__(self, spec: RigSpec, path: Path, nominal: Geometry) -> None:
        self.spec, self.path, self.nominal = spec, path, nominal


def load_rig(path: str | Path) -> Rig:
    """Read and validate a rig file, or the rig of a campaign file: its inline `[rig]` table or
    the rig file its `rig = "PATH"` names (relative to the campaign file)."""
    path = Path(path)
    doc = load_toml(path)
    if "rig" in doc and "devices" not in doc:
        if isinstance(doc["rig"], dict):
            return rig_from_dict(doc["rig"], path, path.parent, prefix="rig")
        if isinstance(doc["rig"], str):
            rig_path = path.parent / doc["rig"]
            return rig_from_dict(load_toml(rig_path, "rig"), rig_path, rig_path.parent)
        raise InputError(str(path), "rig", "expected a rig file's path or a [rig] table")
    return rig_from_dict(doc, path, path.parent)


def rig_from_dict(doc: Any, source: str | Path, base_dir: str | Path, prefix: str = "") -> Rig:
    """Validate a rig table (a rig file's document, or a campaign's inline `[rig]`) and load its
    geometry, relative to `base_dir`; errors name `source` and the key, after `prefix`."""
    path = Path(source)
    try:
        spec = RigSpec.model_validate(doc)
    except ValidationError as exc:
        raise input_error(exc, path, prefix) from None
    geo = (Path(base_dir) / spec.geometry).resolve()
    try:
        nominal = Geometry.load(geo)
    except GeometryError as exc:
        key = f"{prefix}.geometry" if prefix else "geometry"
        raise InputError(str(path), key, str(exc)) from None
    return Rig(spec, path, nominal)
