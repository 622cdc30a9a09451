"""The campaign file (TOML): what a calibration campaign does, validated with pydantic.

Tables: `[campaign]` (name, seed, output), `rig` (a rig file's path, or an inline `[rig]` table in
the rig-file format), `geometry` (the nominal, default the rig's), `[postures]`, `[workspace]`,
`[motion]`, `[settle]`, `[acquire]`, `[faults]`, `[identify]`, `[telemetry.mqtt]`; every key and
its default is in the README. Lengths in m, angles in degrees where a key ends in `_deg`, times in
s, like the geometry file. Every problem is one `InputError` naming the file, the key, the value
and what was expected.

`load_campaign(path, overrides)` applies `--set` overrides to the raw document, validates it,
loads the rig, the geometry and a posture file, and resolves what depends on other keys (the
posture count of a file, the seeds, the acquisition time). The result, `Campaign`, is one object:
its `text()` is the resolved campaign as TOML (rig inline, paths absolute), which reads back to
the same campaign, so that a run can record it and a resume rebuild the same plan
(`plan_spec()` is what the sequencer plans from).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import tomli_w
from pydantic import Field, ValidationError, field_validator, model_validator

from calib import Geometry, GeometryError, InputError
from calib.files import check_regular_input, load_toml
from calib.identification import LOSSES, METHODS
from calib.parameters import match_names
from daq.overrides import Override, apply_overrides, blame
from daq.posture_file import PostureFile, read_postures
from daq.rigfile import Rig, rig_from_dict
from daq.schema import Strict, input_error
from sequencer import (
    Adapt,
    Limits,
    ModelError,
    Motion,
    PlanError,
    PlanSpec,
    PostureRequest,
    Timing,
)

MAX_SEED = 2**63 - 1
MAX_POSTURES = 100_000

Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Seed = Annotated[int, Field(ge=0, le=MAX_SEED)]


class CampaignMeta(Strict):
    name: str = "campaign"
    seed: Seed = 1
    output: str = "run.h5"


class ModelErrorSpec(Strict):
    lateral: NonNegative = 0.040
    vertical: NonNegative = 0.005
    orientation_deg: Annotated[float, Field(ge=0.0, le=10.0)] = 1.0

    def model(self) -> ModelError:
        return ModelError(self.lateral, self.vertical, self.orientation_deg)


def _adapted_error() -> ModelErrorSpec:
    return ModelErrorSpec(lateral=0.003, vertical=0.003, orientation_deg=0.3)


class AdaptSpec(Strict):
    enabled: bool = False
    count: Annotated[int, Field(ge=1, le=MAX_POSTURES)] = 25
    model_error: ModelErrorSpec = Field(default_factory=_adapted_error)


class GridSpec(Strict):
    lvdt_levels: Annotated[int, Field(ge=1, le=20)] = 3
    phi_levels: Annotated[int, Field(ge=1, le=20)] = 3


class PosturesSpec(Strict):
    count: Annotated[int, Field(gt=0, le=MAX_POSTURES)] | None = None
    strategy: Literal["random", "grid", "file", "optimal"] = "optimal"
    file: str | None = None
    seed: Seed | None = None
    order: Literal["shortest", "as-given"] = "shortest"
    min_separation: NonNegative = 0.002
    candidates: Annotated[int, Field(ge=1, le=200_000)] = 2000
    criterion: Literal["d", "a"] = "d"
    grid: GridSpec = Field(default_factory=GridSpec)
    adapt: AdaptSpec = Field(default_factory=AdaptSpec)


class WorkspaceSpec(Strict):
    tilt_limit_deg: Annotated[float, Field(gt=0.0, le=60.0)] = 20.0
    platform_tilt_deg: Annotated[float, Field(ge=0.0, le=45.0)] = 6.0
    phi_limit_deg: Annotated[float, Field(ge=0.0, le=180.0)] = 15.0
    lvdt_margin: NonNegative = 0.001
    stroke_margin: NonNegative = 0.002
    max_condition: Annotated[float, Field(ge=1.0, allow_inf_nan=False)] = 10.0
    model_error: ModelErrorSpec = Field(default_factory=ModelErrorSpec)

    def limits(self) -> Limits:
        return Limits(
            tilt_limit_deg=self.tilt_limit_deg,
            platform_tilt_deg=self.platform_tilt_deg,
            phi_limit_deg=self.phi_limit_deg,
            lvdt_margin=self.lvdt_margin,
            stroke_margin=self.stroke_margin,
            max_condition=self.max_condition,
            model_error=self.model_error.model(),
        )


class MotionSpec(Strict):
    slider_speed: Positive = 0.025
    slider_acceleration: Positive = 0.25
    waypoint_spacing: Positive = 0.005
    waypoint_spacing_deg: Positive = 1.0
    setpoint_rate: Annotated[float, Field(gt=0.0, le=10_000.0)] = 100.0
    return_home: bool = True

    def motion(self) -> Motion:
        return Motion(
            self.slider_speed,
            self.slider_acceleration,
            self.waypoint_spacing,
            self.waypoint_spacing_deg,
            self.setpoint_rate,
        )


class ToleranceSpec(Strict):
    sliders: Positive = 1e-5
    lvdt: Positive = 1e-5
    alpha: Positive = 2e-5
    beta: Positive = 2e-5
    phi: Positive = 3e-5


class SettleSpec(Strict):
    mode: Literal["window", "delay"] = "window"
    window: Positive = 0.5
    timeout: Positive = 5.0
    delay: Positive = 1.0
    tolerance: ToleranceSpec = Field(default_factory=ToleranceSpec)

    @model_validator(mode="after")
    def _window_fits(self) -> SettleSpec:
        if self.window >= self.timeout:
            raise ValueError(
                f"timeout: {self.timeout} s must be longer than the window ({self.window} s)"
            )
        return self


class AcquireSpec(Strict):
    duration: Positive | None = None
    samples: Annotated[int, Field(ge=1, le=1_000_000)] | None = None

    @model_validator(mode="after")
    def _one(self) -> AcquireSpec:
        if self.duration is not None and self.samples is not None:
            raise ValueError("give acquire.duration or acquire.samples, not both")
        return self


Action = Literal["retry", "skip", "pause", "abort"]


class FaultRule(Strict):
    action: Action = "retry"
    retries: Annotated[int, Field(ge=0, le=100)] = 2
    then: Literal["skip", "abort"] = "skip"


def _rule(action: Action, **kw: Any) -> Any:
    return Field(default_factory=lambda: FaultRule(action=action, **kw))


# the campaign's fault kinds and the health events (or runtime conditions) they stand for
FAULT_KINDS = {
    "stale": "Stale",
    "sequence_gap": "SequenceGap",
    "duplicate_frame": "DuplicateFrame",
    "stuck_value": "StuckValue",
    "noise_burst": "NoiseBurst",
    "parse_error": "ParseError",
    "device_fault": "DeviceFault",
    "transport_down": "TransportDown",
    "guard_stop": "GuardStop",
    "in_position_timeout": "InPositionTimeout",
    "settle_timeout": "SettleTimeout",
}


class FaultsSpec(Strict):
    pause_timeout: Positive = 30.0
    stale: FaultRule = _rule("retry")
    sequence_gap: FaultRule = _rule("retry")
    duplicate_frame: FaultRule = _rule("retry")
    stuck_value: FaultRule = _rule("retry")
    noise_burst: FaultRule = _rule("retry")
    parse_error: FaultRule = _rule("retry")
    device_fault: FaultRule = _rule("abort")
    transport_down: FaultRule = _rule("pause")
    guard_stop: FaultRule = _rule("skip")
    in_position_timeout: FaultRule = _rule("retry")
    settle_timeout: FaultRule = _rule("retry")

    @model_validator(mode="before")
    @classmethod
    def _shorthand(cls, v: Any) -> Any:
        """`stale = "skip"` is `stale = { action = "skip" }`."""
        if isinstance(v, dict):
            return {k: {"action": r} if isinstance(r, str) else r for k, r in v.items()}
        return v

    def rules(self) -> dict[str, FaultRule]:
        """The rule for every health event kind (`Stale`, `SequenceGap`, ...)."""
        return {kind: getattr(self, key) for key, kind in FAULT_KINDS.items()}


class IdentifySpec(Strict):
    enabled: bool = True
    method: Literal[METHODS] = "fk"  # type: ignore[valid-type]
    holdout: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.2
    fix: list[str] = Field(default_factory=list)
    loss: Literal[LOSSES] = "linear"  # type: ignore[valid-type]


_ENV_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


class MqttSpec(Strict):
    """`[telemetry.mqtt]`: where `daq run` publishes its live status (see daq/telemetry/).

    Checked here: every value's type and range, the topic prefix (MQTT levels without wildcards),
    the pairs that need each other (`ca_file` needs `tls`, `password_env` needs `user`); the CA
    file's existence is checked when the campaign is resolved. Not checked here: the password's
    variable being set and the CA file's contents (`daq run` does both before it connects), the
    broker being reachable (never: the run does not wait for it).
    """

    enabled: bool = True
    host: Annotated[str, Field(min_length=1, max_length=253)] = "localhost"
    port: Annotated[int, Field(ge=1, le=65535)] | None = None  # resolved: 1883, 8883 with TLS
    prefix: Annotated[str, Field(min_length=1, max_length=200)] = "hexdaq"
    qos: Annotated[int, Field(ge=0, le=2)] = 1
    tls: bool = False
    ca_file: Annotated[str, Field(min_length=1)] | None = None
    user: Annotated[str, Field(min_length=1, max_length=256)] | None = None
    password_env: Annotated[str, Field(min_length=1, max_length=256)] | None = None
    commands: bool = False
    queue: Annotated[int, Field(ge=1, le=100_000)] = 1000
    keepalive: Annotated[int, Field(ge=5, le=3600)] = 30
    timeout: Annotated[float, Field(gt=0.0, le=60.0, allow_inf_nan=False)] = 5.0

    @field_validator("host")
    @classmethod
    def _host(cls, v: str) -> str:
        if any(c.isspace() or not c.isprintable() for c in v) or "/" in v:
            raise ValueError(f"{v!r} is not a host name or address")
        return v

    @field_validator("prefix")
    @classmethod
    def _prefix(cls, v: str) -> str:
        why = None
        if "+" in v or "#" in v:
            why = "holds a wildcard (+ or #)"
        elif v.startswith("$"):
            why = "starts with $ (the broker's own topics)"
        elif any(not c.isprintable() for c in v):
            why = "holds a control character"
        elif "" in v.split("/"):
            why = "has an empty level (a leading, trailing or double /)"
        if why:
            raise ValueError(f"{v!r} {why}; expected topic levels separated by /, like hexdaq/rig1")
        return v

    @field_validator("password_env")
    @classmethod
    def _env_name(cls, v: str) -> str:
        if not _ENV_NAME.fullmatch(v):
            raise ValueError(
                f"{v!r} is not an environment variable's name (letters, digits, _); give the "
                "name of the variable that holds the password, not the password"
            )
        return v

    @model_validator(mode="after")
    def _pairs(self) -> MqttSpec:
        if self.ca_file is not None and not self.tls:
            raise ValueError("ca_file: given, but tls = false; set tls = true to use it")
        if self.password_env is not None and self.user is None:
            raise ValueError("password_env: a password needs a user name (user)")
        return self


class TelemetrySpec(Strict):
    mqtt: MqttSpec | None = None


class CampaignSpec(Strict):
    campaign: CampaignMeta = Field(default_factory=CampaignMeta)
    rig: str | dict[str, Any]
    geometry: str | None = None
    postures: PosturesSpec = Field(default_factory=PosturesSpec)
    workspace: WorkspaceSpec = Field(default_factory=WorkspaceSpec)
    motion: MotionSpec = Field(default_factory=MotionSpec)
    settle: SettleSpec = Field(default_factory=SettleSpec)
    acquire: AcquireSpec = Field(default_factory=AcquireSpec)
    faults: FaultsSpec = Field(default_factory=FaultsSpec)
    identify: IdentifySpec = Field(default_factory=IdentifySpec)
    telemetry: TelemetrySpec | None = None


@dataclasses.dataclass(frozen=True, eq=False)
class Campaign:
    """A validated, resolved campaign: `spec` with every default and dependent value filled in
    (the rig inline, paths absolute), the rig, the nominal geometry, the postures of a file; the
    files read (`inputs`), the nominal's path as the campaign names it (`geometry_path`)."""

    path: Path
    spec: CampaignSpec
    rig: Rig
    nominal: Geometry
    postures_file: PostureFile | None
    overrides: tuple[Override, ...]
    inputs: tuple[Path, ...]
    geometry_path: Path

    def text(self) -> str:
        """The resolved campaign as TOML; `loads_campaign` reads it back to the same campaign."""
        head = [f"# resolved from {self.path}"]
        head += [f"# --set {ov.text}" for ov in self.overrides]
        return "\n".join(head) + "\n" + tomli_w.dumps(_dump(self.spec))

    def plan_error(self, exc: PlanError) -> InputError:
        """The one line that tells a `PlanError` of this campaign's plan: a posture file's row by
        its file, row and line; anything else by the campaign file and the key."""
        pf = self.postures_file
        if exc.row is not None and pf is not None:
            message = exc.message.split(": ", 1)[1] if ": " in exc.message else exc.message
            return InputError(str(pf.path), pf.where(exc.row), message)
        return InputError(str(self.path), exc.key, exc.message)

    @property
    def acquire_duration(self) -> float:
        """Seconds of acquisition per posture: `acquire.duration`, or `acquire.samples` of the
        rig's slowest channel."""
        a = self.spec.acquire
        if a.duration is not None:
            return a.duration
        assert a.samples is not None
        return a.samples / _slowest_rate(self.rig)

    def plan_spec(self) -> PlanSpec:
        """What the sequencer plans from."""
        s = self.spec
        p = s.postures
        assert p.count is not None and p.seed is not None
        req = PostureRequest(
            strategy=p.strategy,
            count=p.count,
            seed=p.seed,
            separation=p.min_separation,
            candidates=p.candidates,
            criterion=p.criterion,
            lvdt_levels=p.grid.lvdt_levels,
            phi_levels=p.grid.phi_levels,
            rows=self.postures_file.poses if self.postures_file else None,
            order=p.order,
            fixed=tuple(s.identify.fix),
        )
        timing = Timing(
            settle_mode=s.settle.mode,
            window=s.settle.window,
            timeout=s.settle.timeout,
            delay=s.settle.delay,
            acquire=self.acquire_duration,
        )
        adapt = Adapt(p.adapt.count, p.adapt.model_error.model()) if p.adapt.enabled else None
        return PlanSpec(
            postures=req,
            limits=s.workspace.limits(),
            motion=s.motion.motion(),
            timing=timing,
            return_home=s.motion.return_home,
            adapt=adapt,
        )


def _dump(spec: CampaignSpec) -> dict[str, Any]:
    return spec.model_dump(mode="python", exclude_none=True)


def _validation(exc: ValidationError, source: Path, overrides: Sequence[Override]) -> InputError:
    err = input_error(exc, source)
    return InputError(err.source, err.key, err.message + blame(err.key, overrides))


def _slowest_rate(rig: Rig) -> float:
    """The slowest stream rate (Hz) among the rig's devices, for acquire.samples."""
    rates = []
    for dev in rig.spec.devices.values():
        for k in ("rate_hz", "update_hz", "status_hz"):
            v = dev.settings.get(k)
            if isinstance(v, int | float) and not isinstance(v, bool) and v > 0:
                rates.append(float(v))
    return min(rates) if rates else 50.0


def load_campaign(path: str | Path, overrides: Sequence[Override] = ()) -> Campaign:
    """Read, override, validate and resolve a campaign file."""
    path = Path(path)
    return _resolve(load_toml(path), path, tuple(overrides))


def loads_campaign(text: str, source: str | Path, overrides: Sequence[Override] = ()) -> Campaign:
    """Read a campaign from TOML text (a recorded `Campaign.text()`); `source` names it and
    anchors its relative paths; `overrides` as `load_campaign`'s."""
    from calib.files import parse_toml

    return _resolve(parse_toml(text, str(source)), Path(source), tuple(overrides))


def _read_rig_file(path: Path) -> dict[str, Any]:
    doc = load_toml(path, "rig")
    if "rig" in doc and isinstance(doc["rig"], dict) and "devices" not in doc:
        return doc["rig"]  # a campaign file that holds its rig inline
    return doc


def _either_acquire(doc: dict[str, Any], overrides: tuple[Override, ...]) -> None:
    """`acquire.duration` and `acquire.samples` exclude each other: one set by --set replaces
    the other given in the file (both set by --set stay an error)."""
    acquire = doc.get("acquire")
    if not isinstance(acquire, dict):
        return
    given = {ov.key for ov in overrides}
    for key, other in (("duration", "samples"), ("samples", "duration")):
        if f"acquire.{key}" in given and f"acquire.{other}" not in given:
            acquire.pop(other, None)


def _resolve(doc: dict[str, Any], path: Path, overrides: tuple[Override, ...]) -> Campaign:
    base = path.parent
    below_rig = [ov for ov in overrides if ov.parts[0] == "rig" and len(ov.parts) > 1]
    _either_acquire(doc, overrides)
    apply_overrides(doc, [ov for ov in overrides if ov not in below_rig])
    rig_file = isinstance(doc.get("rig"), str)
    if not rig_file:
        apply_overrides(doc, below_rig)
    try:
        spec = CampaignSpec.model_validate(doc)
    except ValidationError as exc:
        raise _validation(exc, path, overrides) from None
    inputs = [path]
    # the rig: a rig file (which `--set rig.KEY=...` reaches into) or an inline table
    if isinstance(spec.rig, str):
        rig_path = base / spec.rig
        rig_doc = _read_rig_file(rig_path)
        apply_overrides(rig_doc, below_rig, strip=1)
        try:
            rig = rig_from_dict(rig_doc, rig_path, rig_path.parent)
        except InputError as exc:
            why = exc.message + blame(exc.key, below_rig, "rig")
            raise InputError(exc.source, exc.key, why) from None
        inputs.append(rig_path)
        rig_base = rig_path.parent
    else:
        try:
            rig = rig_from_dict(spec.rig, path, base, prefix="rig")
        except InputError as exc:
            why = exc.message + blame(exc.key, overrides)
            raise InputError(exc.source, exc.key, why) from None
        rig_base = base
    rig_geometry = rig_base / rig.spec.geometry
    # the nominal geometry
    if spec.geometry is not None:
        geo_path = base / spec.geometry
        try:
            nominal = Geometry.load(geo_path)
        except GeometryError as exc:
            raise InputError(
                str(path), "geometry", str(exc) + blame("geometry", overrides)
            ) from None
    else:
        geo_path, nominal = rig_geometry, rig.nominal
    inputs.append(geo_path)
    margin = spec.workspace.lvdt_margin
    if margin >= nominal.lvdt_range:
        raise InputError(
            str(path),
            "workspace.lvdt_margin",
            f"{margin * 1e3:g} mm leaves nothing of the LVDT's range (+/-"
            f"{nominal.lvdt_range * 1e3:g} mm, device.lvdt_range of {geo_path.name})"
            + blame("workspace.lvdt_margin", overrides),
        )
    if rig_geometry.resolve() != geo_path.resolve():
        inputs.append(rig_geometry)
    # postures
    p = spec.postures
    pfile: PostureFile | None = None
    updates: dict[str, Any] = {}
    if p.strategy == "file":
        if p.file is None:
            raise InputError(str(path), "postures.file", "missing (required by strategy 'file')")
        pfile = read_postures(base / p.file)
        inputs.append(base / p.file)
        n = len(pfile.poses)
        if n > MAX_POSTURES:
            raise InputError(
                str(base / p.file), "", f"holds {n} postures, more than {MAX_POSTURES}"
            )
        if p.count is not None and p.count != n:
            raise InputError(
                str(path),
                "postures.count",
                f"{p.count} does not match the {n} postures of {p.file}"
                + blame("postures.count", overrides),
            )
        updates["count"] = n
        updates["file"] = str((base / p.file).resolve())
    elif p.count is None:
        updates["count"] = 100
    count = updates.get("count", p.count)
    if p.seed is None:
        updates["seed"] = spec.campaign.seed
    if p.adapt.enabled and p.adapt.count >= count:
        raise InputError(
            str(path),
            "postures.adapt.count",
            f"{p.adapt.count} leaves no posture for the second stage (postures.count = {count})",
        )
    # identification
    ident = spec.identify
    try:
        free = ~match_names(ident.fix)
    except InputError as exc:
        raise InputError(str(path), "identify.fix", f"{exc.key!r} {exc.message}") from None
    n_free = int(free.sum())
    if ident.enabled and n_free == 0:
        raise InputError(
            str(path),
            "identify.fix",
            "fixes every parameter: nothing is left to identify (or set identify.enabled = false)"
            + blame("identify.fix", overrides),
        )

    def identified(n: int) -> int:  # as `calib.evaluation.split_holdout` splits
        return n - round(ident.holdout * n)

    used = identified(count)
    if ident.enabled and 4 * used <= n_free:
        need = next(n for n in range(count, 100 * n_free) if 4 * identified(n) > n_free)
        raise InputError(
            str(path),
            "postures.count",
            f"{count} postures ({used} after the hold-out) give {4 * used} equations for "
            f"{n_free} parameters: identify.enabled needs at least {need}"
            + blame("postures.count", overrides),
        )
    telemetry = _resolve_telemetry(spec.telemetry, base, inputs)
    acquire = spec.acquire
    if acquire.duration is None and acquire.samples is None:
        acquire = acquire.model_copy(update={"duration": 0.5})
    rig_dump = rig.spec.model_dump(mode="python", exclude_none=True)
    rig_dump["geometry"] = str(rig_geometry.resolve())
    resolved = spec.model_copy(
        update={
            "rig": rig_dump,
            "geometry": str(geo_path.resolve()),
            "postures": p.model_copy(update=updates),
            "acquire": acquire,
            "telemetry": telemetry,
        }
    )
    return Campaign(path, resolved, rig, nominal, pfile, overrides, tuple(inputs), geo_path)


def _resolve_telemetry(
    spec: TelemetrySpec | None, base: Path, inputs: list[Path]
) -> TelemetrySpec | None:
    """`[telemetry.mqtt]` resolved: the port its TLS setting implies when none is given, the CA
    file checked to be a regular file and made absolute (and counted among the inputs)."""
    mqtt = spec.mqtt if spec is not None else None
    if mqtt is None:
        return spec
    updates: dict[str, Any] = {}
    if mqtt.port is None:
        updates["port"] = 8883 if mqtt.tls else 1883
    if mqtt.ca_file is not None:
        ca = check_regular_input(base / mqtt.ca_file, "telemetry.mqtt.ca_file")
        inputs.append(ca)
        updates["ca_file"] = str(ca.resolve())
    return spec.model_copy(update={"mqtt": mqtt.model_copy(update=updates)})
