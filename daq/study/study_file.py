"""The study file (TOML): the grid of a Monte-Carlo study, validated with pydantic.

Tables (every key optional but `grid.postures`; lengths in m, angles in degrees where the key
ends in `_deg`):

- `[study]`: `name`, `seed` (the study's seed, every cell's seeds derive from it and the cell's
  grid coordinates), `output` (the directory `--out` defaults to, relative to the current
  directory like a campaign's `output`), `holdout_postures` (random postures of each true rig,
  measured apart from every campaign, on which the hold-out RMS is computed);
- `[grid]`: the dimensions, each a list, crossed in this order: `rigs` (nominal geometry files,
  relative to the study file), `errors` (the simulator's error settings: a preset's name,
  `PRESET without EFFECT,...` or `PRESET only EFFECT,...`), `model_extensions` (the identified
  model: `none` for the paper's, or groups of the extended model as `daq identify
  --model-extension` takes them, `ujoint,encoder` or `all`), `strategies` (posture strategies of
  the sequencer: random, grid, optimal), `postures` (posture counts), `noise` (factors on the
  simulator's sensor noise), and `seeds` (replicates: a count);
- `[postures]`: the sequencer's settings shared by every cell (`min_separation`, `candidates`,
  `criterion`, `grid.lvdt_levels`, `grid.phi_levels`), as in a campaign file;
- `[workspace]`: the plan's limits, as in a campaign file;
- `[identify]`: `method`, `loss`, `fix`, as in a campaign file (no hold-out fraction: the
  hold-out set is `study.holdout_postures`), and `max_evaluations`, the identifier's limit of
  function evaluations (100, as `daq identify`; a cell that reaches it keeps its estimate, with
  the status `not converged`).

`load_study(path)` reads, validates and resolves a study (the geometry files loaded); every
problem is one `InputError` naming the file, the key, the value and what was expected.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Literal

from pydantic import AfterValidator, Field, ValidationError, field_validator, model_validator

from calib import Geometry, InputError
from calib.extension import EXTENSION_NAMES, parse_extensions
from calib.files import load_toml
from calib.identification import LOSSES, METHODS
from calib.parameters import PARAMETER_NAMES, match_names
from daq.campaign import MAX_POSTURES, MAX_SEED, GridSpec, WorkspaceSpec
from daq.schema import Strict, input_error
from daq.study import simulator

STRATEGIES = ("random", "grid", "optimal")
MAX_CELLS = 100_000
MAX_SEEDS = 10_000

Seed = Annotated[int, Field(ge=0, le=MAX_SEED)]
Count = Annotated[int, Field(ge=1, le=MAX_POSTURES)]
Noise = Annotated[float, Field(ge=0.0, le=100.0, allow_inf_nan=False)]


def _distinct(values: list) -> list:
    for i, v in enumerate(values):
        if v in values[:i]:
            raise ValueError(f"{v!r} is given twice (items {values.index(v) + 1} and {i + 1})")
    return values


def _known_preset(text: str) -> str:
    simulator.parse_errors(text)
    return text


Preset = Annotated[str, AfterValidator(_known_preset)]


def _known_extension(text: str) -> str:
    """The canonical name of a model extension setting: `none` (the paper's model) or its
    groups in the identifier's order, joined by commas."""
    if text.strip() in ("", "none"):
        return "none"
    try:
        groups = parse_extensions(text)
    except InputError as exc:
        raise ValueError(f"{exc.key!r} {exc.message}") from None
    if not groups:
        raise ValueError(f"{text!r} names no extension")
    return ",".join(groups)


Extension = Annotated[str, AfterValidator(_known_extension)]


def _known_pattern(pattern: str) -> str:
    try:
        match_names((pattern,), PARAMETER_NAMES + EXTENSION_NAMES)
    except InputError as exc:
        raise ValueError(f"{pattern!r} {exc.message}") from None
    return pattern


Pattern = Annotated[str, AfterValidator(_known_pattern)]


class StudyMeta(Strict):
    name: str = "study"
    seed: Seed = 1
    output: Annotated[str, Field(min_length=1)] = "study"
    holdout_postures: Annotated[int, Field(ge=2, le=10_000)] = 200


class GridDims(Strict):
    rigs: Annotated[list[Annotated[str, Field(min_length=1)]], Field(min_length=1)] = Field(
        default_factory=lambda: ["hexaslide.toml"]
    )
    errors: Annotated[list[Preset], Field(min_length=1)] = Field(default_factory=lambda: ["table1"])
    model_extensions: Annotated[list[Extension], Field(min_length=1)] = Field(
        default_factory=lambda: ["none"]
    )
    strategies: Annotated[list[Literal[STRATEGIES]], Field(min_length=1)] = Field(  # type: ignore[valid-type]
        default_factory=lambda: ["random"]
    )
    postures: Annotated[list[Count], Field(min_length=1)]
    noise: Annotated[list[Noise], Field(min_length=1)] = Field(default_factory=lambda: [1.0])
    seeds: Annotated[int, Field(ge=1, le=MAX_SEEDS)] = 1

    @field_validator("rigs", "errors", "model_extensions", "strategies", "postures", "noise")
    @classmethod
    def _no_repeats(cls, v: list) -> list:
        return _distinct(v)


class StudyPostures(Strict):
    min_separation: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] = 0.002
    candidates: Annotated[int, Field(ge=1, le=200_000)] = 2000
    criterion: Literal["d", "a"] = "d"
    grid: GridSpec = Field(default_factory=GridSpec)


class StudyIdentify(Strict):
    method: Literal[METHODS] = "fk"  # type: ignore[valid-type]
    loss: Literal[LOSSES] = "linear"  # type: ignore[valid-type]
    fix: list[Pattern] = Field(default_factory=list)
    max_evaluations: Annotated[int, Field(ge=1, le=10_000)] = 100

    @field_validator("fix")
    @classmethod
    def _not_all(cls, v: list[str]) -> list[str]:
        if match_names(tuple(v), PARAMETER_NAMES + EXTENSION_NAMES)[: len(PARAMETER_NAMES)].all():
            raise ValueError("fixes every parameter: nothing is left to identify")
        return v


class StudySpec(Strict):
    study: StudyMeta = Field(default_factory=StudyMeta)
    grid: GridDims
    postures: StudyPostures = Field(default_factory=StudyPostures)
    workspace: WorkspaceSpec = Field(default_factory=WorkspaceSpec)
    identify: StudyIdentify = Field(default_factory=StudyIdentify)

    @model_validator(mode="after")
    def _extensions_need_fk(self) -> StudySpec:
        if self.identify.method != "fk" and self.grid.model_extensions != ["none"]:
            raise ValueError(
                "grid.model_extensions: a model extension needs identify.method = 'fk', "
                f"got {self.identify.method!r}"
            )
        return self


@dataclasses.dataclass(frozen=True, eq=False)
class Study:
    """A validated study: its file, its settings and the nominal geometry of each rig."""

    path: Path
    spec: StudySpec
    rigs: tuple[Geometry, ...]

    @property
    def n_cells(self) -> int:
        g = self.spec.grid
        return (
            len(g.rigs)
            * len(g.errors)
            * len(g.model_extensions)
            * len(g.strategies)
            * len(g.postures)
            * len(g.noise)
        ) * g.seeds

    @property
    def inputs(self) -> list[Path]:
        """The files the study reads (which no output may replace)."""
        return [self.path] + [self.path.parent / r for r in self.spec.grid.rigs]


def load_study(path: str | Path) -> Study:
    """Read and validate a study file, and load its rigs' geometry files."""
    path = Path(path)
    doc = load_toml(path)
    try:
        spec = StudySpec.model_validate(doc)
    except ValidationError as exc:
        raise input_error(exc, path) from None
    rigs = []
    for i, name in enumerate(spec.grid.rigs):
        try:
            rigs.append(Geometry.load(path.parent / name))
        except InputError as exc:
            raise InputError(str(path), f"grid.rigs[{i + 1}]", str(exc)) from None
    study = Study(path, spec, tuple(rigs))
    if study.n_cells > MAX_CELLS:
        raise InputError(
            str(path),
            "grid",
            f"{study.n_cells} campaigns in the grid, at most {MAX_CELLS} (fewer values or seeds)",
        )
    return study
