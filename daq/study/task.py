"""One cell of a study: a synthetic campaign and its identification, a pure function of the cell
and the study's shared settings (no I/O, no clock but the elapsed time it reports).

What a cell does, with the pieces `daq run` and `daq identify` use:

1. draws the true rig of the cell's error preset (`simulator.true_rig`);
2. plans the campaign's postures with the sequencer (`make_plan`, the cell's strategy and count,
   the study's `[postures]` and `[workspace]` settings), as `daq run` plans them on the nominal;
3. measures them on the true rig with the cell's noise level (`simulator.measure`);
4. identifies from the valid postures as `daq identify` does (`run_identification`, the study's
   `[identify]` settings and the cell's model extension, as `--model-extension`; nothing held
   out of the campaign);
5. measures `holdout_postures` random postures of the same true rig apart from the campaign and
   compares the nominal and identified models on them (the hold-out RMS; with a model
   extension, the extended model's, as `daq identify` gives Table I): the same set for
   every strategy and count of a replicate, so that they are compared on equal terms.

Not modelled: the time a campaign takes on the rig, faults, retries, an adaptive campaign's
second plan; a posture the plan makes but the true rig cannot reach is kept invalid, as in a run.
A plan the sequencer refuses or an identification that cannot be made is a row with its reason
(`status`), not an error of the study.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from calib import Geometry, IdentificationError, IdentifyOptions, InputError
from calib.evaluation import compare
from calib.extension import extension_names
from calib.extension_identify import extended_compare
from calib.parameters import PARAMETER_NAMES, match_names
from calib.statistics import COMPONENTS, ErrorStats
from daq.identification_report import run_identification
from daq.runfile import RunData
from daq.study import simulator
from daq.study.grid import Cell, cell_seeds
from sequencer import Limits, PlanError, PlanSpec, PostureRequest, make_plan

# per-component Table I figures in the table: mm for x, y, z, degrees for phi
UNITS = {"x": ("mm", 1e3), "y": ("mm", 1e3), "z": ("mm", 1e3), "phi": ("deg", math.degrees(1.0))}
FIGURE_SETS = ("before", "after", "holdout_before", "holdout_after")


@dataclasses.dataclass(frozen=True, eq=False)
class Shared:
    """What every cell of a study shares: the study's seed, the nominal geometry by rig name,
    the sequencer's settings, the identification's options and the hold-out size."""

    seed: int
    nominals: dict[str, Geometry]
    postures: dict[str, Any]
    limits: Limits
    options: IdentifyOptions
    holdout_postures: int


def columns() -> list[str]:
    """The table's columns, in order."""
    figures = [f"{s}_{c}_{UNITS[c][0]}" for s in FIGURE_SETS for c in COMPONENTS]
    return [
        "index",
        "rig",
        "errors",
        "model_extension",
        "strategy",
        "postures",
        "noise",
        "replicate",
        "status",
        "n_valid",
        "n_used",
        "n_holdout",
        *figures,
        "holdout_after_position_mm",
        "condition_number",
        "rank",
        "n_free",
        "iterations",
        "elapsed_s",
    ]


def _plan(shared: Shared, nominal: Geometry, strategy: str, count: int, seed: int) -> np.ndarray:
    p = shared.postures
    req = PostureRequest(
        strategy=strategy,
        count=count,
        seed=seed,
        separation=p["min_separation"],
        candidates=p["candidates"],
        criterion=p["criterion"],
        lvdt_levels=p["lvdt_levels"],
        phi_levels=p["phi_levels"],
        fixed=_matching(shared.options.fixed, PARAMETER_NAMES),
    )
    return make_plan(PlanSpec(postures=req, limits=shared.limits), nominal).poses


def _figures(tag: str, stats: ErrorStats | None) -> dict[str, float | None]:
    out: dict[str, float | None] = {}
    for i, c in enumerate(COMPONENTS):
        unit, scale = UNITS[c]
        v = float(stats.rms[i]) * scale if stats is not None else math.nan
        out[f"{tag}_{c}_{unit}"] = v if math.isfinite(v) else None
    return out


def run_cell(cell: Cell, shared: Shared) -> dict[str, Any]:
    """The table row of one cell (see the module); `elapsed_s` is the only figure that is not a
    function of the cell and the shared settings."""
    start = time.perf_counter()
    seeds = cell_seeds(shared.seed, cell)
    nominal = shared.nominals[cell.rig]
    row: dict[str, Any] = dict.fromkeys(columns())
    row.update(cell.settings())
    truth = simulator.true_rig(nominal, cell.errors, seeds.truth)
    try:
        poses = _plan(shared, nominal, cell.strategy, cell.postures, seeds.plan)
        hold_poses = _plan(shared, nominal, "random", shared.holdout_postures, seeds.holdout_plan)
    except PlanError as exc:
        row.update(status=f"plan refused: {exc}", elapsed_s=time.perf_counter() - start)
        return row
    meas, valid = simulator.measure(nominal, truth, cell.errors, poses, seeds.noise, cell.noise)
    hold, hold_valid = simulator.measure(
        nominal, truth, cell.errors, hold_poses, seeds.holdout_noise, cell.noise
    )
    hold = hold.subset(np.flatnonzero(hold_valid))
    row.update(n_valid=int(np.sum(valid)), n_holdout=len(hold))
    run = RunData(Path(f"cell {cell.index}"), nominal, meas, valid, None, {}, ())
    try:
        report = run_identification(run, nominal, options=_options(shared, cell))
    except IdentificationError as exc:
        row.update(status=f"not identified: {exc}", elapsed_s=time.perf_counter() - start)
        return row
    result = report.result
    if result.extension is None:
        check = compare(nominal, result.identified, hold)
    else:
        check = extended_compare(nominal, result.identified, result.extension, hold)
    ident = result.identifiability
    after = check.after.rms[:3]
    row.update(
        _figures("before", report.train.before)
        | _figures("after", report.train.after)
        | _figures("holdout_before", check.before)
        | _figures("holdout_after", check.after)
    )
    row.update(
        status="ok" if result.success else f"not converged: {result.message}",
        n_used=result.n_used,
        holdout_after_position_mm=float(np.sqrt(np.sum(after**2))) * 1e3,
        condition_number=_finite(ident.condition_number),
        rank=int(ident.rank),
        n_free=int(ident.n_free),
        iterations=int(result.n_iterations),
        elapsed_s=time.perf_counter() - start,
    )
    return row


def _options(shared: Shared, cell: Cell) -> IdentifyOptions:
    """The study's identification options with the cell's model extension; a `fix` pattern
    that names extension parameters only is left out of a cell whose model lacks them (and out of
    the plan's, which knows the paper's parameters only)."""
    groups = () if cell.model_extension == "none" else tuple(cell.model_extension.split(","))
    fixed = _matching(shared.options.fixed, PARAMETER_NAMES + extension_names(groups))
    return dataclasses.replace(shared.options, fixed=fixed, extension=groups)


def _matching(patterns: tuple[str, ...], names: tuple[str, ...]) -> tuple[str, ...]:
    """The patterns that select at least one of `names` (the study file's patterns were checked
    against every parameter of the paper's and the extended model)."""
    out = []
    for pattern in patterns:
        try:
            match_names((pattern,), names)
        except InputError:
            continue
        out.append(pattern)
    return tuple(out)


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None
