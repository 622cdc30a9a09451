"""The limits a plan keeps: the measurement device's range, the robot's strokes, a distance from
singular configurations, and the margins that a wrong nominal model needs.

`ModelError` says how far the true platform may sit from where the nominal model puts it for the
same slider positions; `Limits` holds the device's and the robot's limits with the margins kept
inside them. Both are plain data, checked on construction (ValueError naming the field).
"""

from __future__ import annotations

import dataclasses
import math


def _check_fields(obj: object, prefix: str) -> None:
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        v = getattr(obj, f.name)
        number = isinstance(v, float | int) and not isinstance(v, bool)
        if number and not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{prefix}.{f.name} must be a non-negative number, got {v!r}")


@dataclasses.dataclass(frozen=True)
class ModelError:
    """Bounds of the nominal model's error in the platform's pose, for the same slider positions.

    lateral: horizontal distance (any direction) between the true and the nominal platform
    position, m; vertical: the same along Z, m, counting the error of the device's L0 (both move
    the LVDT reading alike); orientation_deg: angle between the true and the nominal platform
    orientation. The default covers a base that is up to 40 mm off horizontally and 5 mm
    vertically, which is what an uncalibrated HexaSlide may show (the paper's Table I).

    Not modelled: errors that grow with the distance from home beyond these bounds.
    """

    lateral: float = 0.040
    vertical: float = 0.005
    orientation_deg: float = 1.0

    def __post_init__(self) -> None:
        _check_fields(self, "model_error")

    @property
    def radius(self) -> float:
        """The largest position error the bounds allow, m."""
        return math.hypot(self.lateral, self.vertical)


@dataclasses.dataclass(frozen=True)
class Limits:
    """Where a plan may put the platform (angles in degrees, lengths in m).

    The device: the LVDT's range (from the geometry) less `lvdt_margin`, both U joints within
    `tilt_limit_deg`; the platform's orientation within `platform_tilt_deg` (psi, theta) and
    `phi_limit_deg`; the sliders `stroke_margin` inside their strokes; the condition number of the
    column-scaled 6x6 pose Jacobian at most `max_condition` (angle columns times the platform's
    mean joint radius, so that both kinds of column are in metres). The LVDT and tilt limits hold
    for every pose the true platform may take under `model_error`, not just the nominal one.
    """

    tilt_limit_deg: float = 20.0
    platform_tilt_deg: float = 6.0
    phi_limit_deg: float = 15.0
    lvdt_margin: float = 0.001
    stroke_margin: float = 0.002
    max_condition: float = 10.0
    model_error: ModelError = dataclasses.field(default_factory=ModelError)

    def __post_init__(self) -> None:
        _check_fields(self, "workspace")
        if self.max_condition < 1.0:
            raise ValueError(
                f"workspace.max_condition must be at least 1, got {self.max_condition}"
            )

    def with_model_error(self, model_error: ModelError) -> Limits:
        """The same limits for a model known to `model_error`."""
        return dataclasses.replace(self, model_error=model_error)
