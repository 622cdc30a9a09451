"""`daq identify`: from a run file to identified parameters, Table I and a JSON summary.

This module assembles the figures (pure data); `daq.tables` renders them for a person.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial
from typing import Any

import numpy as np

from calib import Geometry, IdentifyOptions, ParameterSpace, identify
from calib.evaluation import Comparison, compare, split_holdout
from calib.extension import units_of
from calib.extension_identify import ExtensionEstimate, extended_compare
from calib.identification import IdentificationResult
from calib.statistics import COMPONENTS, ErrorStats
from daq.runfile import RunData


@dataclasses.dataclass(frozen=True, eq=False)
class IdentifyReport:
    """Everything `daq identify` shows and writes."""

    run: RunData
    result: IdentificationResult
    train: Comparison
    holdout: Comparison | None
    n_invalid: int
    n_holdout: int

    def summary(self) -> dict[str, Any]:
        """The JSON document (m and rad; intervals [low, high]; NaN and inf written as null).

        A free parameter the data cannot identify has `std` null (its variance is unbounded; JSON
        has no inf) with `identifiable` false, in `parameters[name]` and in
        `parameter_identifiable`; `unidentifiable` lists them and `null_directions` gives the
        parameter combinations the data do not see. A fixed parameter has `std` null,
        `free` false and `identifiable` null.
        """
        r = self.result
        out: dict[str, Any] = {
            "run": str(self.run.path),
            "method": r.method,
            "n_input": r.n_input + self.n_holdout,
            "n_invalid": self.n_invalid,
            "n_nonfinite": r.n_nonfinite,
            "n_unassemblable": r.n_unassemblable,
            "n_postures": r.n_used,
            "n_holdout": self.n_holdout,
            **_stats("before", self.train.before),
            **_stats("after", self.train.after),
        }
        if self.holdout is not None:
            out.update(
                {f"holdout_{k}": v for k, v in _stats("before", self.holdout.before).items()}
            )
            out.update({f"holdout_{k}": v for k, v in _stats("after", self.holdout.after).items()})
        ident = r.identifiability
        out.update(
            {
                "success": r.success,
                "message": r.message,
                "iterations": r.n_iterations,
                "function_evaluations": r.nfev,
                "cost_history": list(r.cost_history),
                "sigma2": r.sigma2,
                "residual_ratio": [_num(v) for v in r.residual_ratio],
                "singular_values": [float(s) for s in ident.singular_values],
                "condition_number": _num(ident.condition_number),
                "rank": ident.rank,
                "n_free": ident.n_free,
                "observability_o1": ident.observability_o1,
                "weak_directions": [
                    {"singular_value": w.singular_value, "loadings": dict(w.loadings)}
                    for w in ident.weak
                ],
                "strongly_correlated": [
                    {"a": a, "b": b, "correlation": c} for a, b, c in r.strongly_correlated()[:20]
                ],
                "parameter_std": {
                    n: _num(s) for n, s, f in zip(r.names, r.std, r.free, strict=True) if f
                },
                "parameter_identifiable": {
                    n: bool(i) for n, i, f in zip(r.names, r.identifiable, r.free, strict=True) if f
                },
                "unidentifiable": list(ident.unidentifiable),
                "null_directions": [
                    {"singular_value": w.singular_value, "loadings": dict(w.loadings)}
                    for w in ident.null_directions
                ],
                "parameters": {
                    n: {
                        "nominal": float(p0),
                        "identified": float(p1),
                        "change": float(p1 - p0),
                        "std": _num(s),
                        "free": bool(f),
                        "identifiable": bool(i) if f else None,
                    }
                    for n, p0, p1, s, f, i in zip(
                        r.names,
                        r.p_nominal,
                        r.p_identified,
                        r.std,
                        r.free,
                        r.identifiable,
                        strict=True,
                    )
                },
                "elapsed_s": r.elapsed_s,
            }
        )
        truth = self.true_vector()
        if truth is not None:
            for n, t in zip(r.names, truth, strict=True):
                out["parameters"][n]["true"] = float(t)
        if r.extension is not None:
            out["model_extension"] = extension_summary(r.extension)
        return out

    def true_vector(self) -> np.ndarray | None:
        """The true parameters of a simulated run in the identification's charts, else None."""
        if self.run.truth is None:
            return None
        return ParameterSpace(self.result.nominal).to_vector(self.run.truth)


def extension_summary(x: ExtensionEstimate) -> dict[str, Any]:
    """The `model_extension` section of the JSON document (only with `--model-extension`):
    the groups; per parameter of the selected groups its unit (m, rad, or 1 for dimensionless),
    nominal (0, but encoder.lower_axis's layout), identified, std (null when fixed or
    unidentifiable), free, identifiable (null when fixed) and weak; `weak` lists the weak ones
    (unidentifiable, std above the bound's half-width, or |correlation| > 0.99 with another
    parameter: hold them with --fix), and
    `correlated` the pairs with |correlation| > 0.95 that involve an extension parameter. The
    Table I figures of the document (`rms_after`, `holdout_rms_after`, ...) are those of the
    extended model."""
    params = {}
    for i, n in enumerate(x.names):
        if not x.active[i]:
            continue
        params[n] = {
            "unit": units_of(n),
            "nominal": float(x.nominal[i]),
            "identified": float(x.value[i]),
            "std": _num(x.std[i]) if x.free[i] else None,
            "free": bool(x.free[i]),
            "identifiable": bool(x.identifiable[i]) if x.free[i] else None,
            "weak": n in x.weak,
        }
    return {
        "groups": list(x.groups),
        "parameters": params,
        "weak": list(x.weak),
        "correlated": [{"a": a, "b": b, "correlation": c} for a, b, c in x.correlated()[:20]],
    }


def _num(v: float) -> float | None:
    return None if not math.isfinite(v) else float(v)


def _stats(tag: str, s: ErrorStats) -> dict[str, Any]:
    def comp(v: np.ndarray) -> dict[str, float | None]:
        return {c: _num(x) for c, x in zip(COMPONENTS, v, strict=True)}

    return {
        f"rms_{tag}": comp(s.rms),
        f"mean_{tag}": comp(s.mean),
        f"ci95_{tag}": {
            c: [_num(lo), _num(hi)]
            for c, lo, hi in zip(COMPONENTS, s.ci_low, s.ci_high, strict=True)
        },
    }


def _extended_compare(
    before: Geometry, after: Geometry, m: Any, *, estimate: ExtensionEstimate
) -> Comparison:
    return extended_compare(before, after, estimate, m)


def run_identification(
    run: RunData,
    nominal: Geometry | None = None,
    *,
    holdout: float = 0.0,
    seed: int = 0,
    options: IdentifyOptions | None = None,
) -> IdentifyReport:
    """Identify from the valid, finite rows of `run`; a seeded fraction is held out for checking.

    With a model extension (`options.extension`) Table I is that of the extended model on both
    sides: the nominal geometry with the extension at its nominal values (0) before, the
    identified geometry and extension after."""
    nominal = nominal or run.nominal
    valid_rows = np.flatnonzero(run.valid)
    n_invalid = len(run.valid) - len(valid_rows)
    m = run.measurements.subset(valid_rows)
    train_idx, hold_idx = split_holdout(len(m), holdout, seed)
    result = identify(nominal, m.subset(train_idx), options)
    ext = result.extension
    comp = compare if ext is None else partial(_extended_compare, estimate=ext)
    train = comp(nominal, result.identified, m.subset(train_idx[result.used_rows]))
    hold = comp(nominal, result.identified, m.subset(hold_idx)) if len(hold_idx) else None
    return IdentifyReport(run, result, train, hold, n_invalid, len(hold_idx))
