"""Rendering of identification results for a person: Table I, parameters, identifiability.

Millimetres and degrees here (human-facing output); the JSON and the run file stay in SI units.
"""

from __future__ import annotations

import math

import numpy as np
from rich.console import Console
from rich.table import Table

from calib.parameters import units_of
from calib.statistics import ErrorStats
from daq.identification_report import IdentifyReport

TO_HUMAN = np.array([1e3, 1e3, 1e3, 180.0 / math.pi])


def _fmt(v: float, digits: int = 4) -> str:
    return "-" if not math.isfinite(v) else f"{v:.{digits}f}"


TABLE_DIGITS = (4, 4, 4, 5)  # 0.1 um and 0.01 arcsec-ish: calibrated errors are micrometres


def table_one(before: ErrorStats, after: ErrorStats, title: str) -> Table:
    """The paper's Table I: RMS, mean and the 95 % interval of the mean, before and after."""
    t = Table(title=title, title_justify="left")
    t.add_column("", no_wrap=True, min_width=13)
    t.add_column("", no_wrap=True, min_width=10)
    for head in ("x (mm)", "y (mm)", "z (mm)", "phi (deg)"):
        t.add_column(head, justify="right", no_wrap=True)
    for label, attr in (("RMS", "rms"), ("MEAN", "mean")):
        for i, (row, s) in enumerate((("Nominal", before), ("Calibrated", after))):
            vals = getattr(s, attr) * TO_HUMAN
            t.add_row(
                label if i == 0 else "",
                row,
                *(_fmt(v, d) for v, d in zip(vals, TABLE_DIGITS, strict=True)),
            )
    for i, (row, s) in enumerate((("Nominal", before), ("Calibrated", after))):
        lo, hi = s.ci_low * TO_HUMAN, s.ci_high * TO_HUMAN
        t.add_row(
            "95 % INTERVAL" if i == 0 else "",
            row,
            *(
                f"{_fmt(a, d)} to {_fmt(b, d)}"
                for a, b, d in zip(lo, hi, TABLE_DIGITS, strict=True)
            ),
        )
    return t


def _human(name: str, value: float) -> tuple[float, str]:
    if units_of(name) == "rad":
        return math.degrees(value), "deg"
    return value * 1e3, "mm"


def _std_cell(report: IdentifyReport, i: int) -> str:
    r = report.result
    if not r.free[i]:
        return "fixed"
    if not r.identifiable[i]:
        return "unidentifiable"
    return _fmt(_human(r.names[i], r.std[i])[0])


def parameter_table(report: IdentifyReport) -> Table:
    """Nominal, identified, change and std of every parameter; for a simulated run also the true
    error of the estimate in standard deviations (z). A free parameter the data cannot identify
    shows "unidentifiable" for its std (its variance is unbounded) and no z."""
    r = report.result
    truth = report.true_vector()
    t = Table(title="Parameters", title_justify="left")
    heads = ["parameter", "unit", "nominal", "identified", "change", "std"]
    if truth is not None:
        heads.append("(id - true) / std")
    for head in heads:
        t.add_column(head, justify="left" if head in ("parameter", "unit") else "right")
    for i, name in enumerate(r.names):
        h0, unit = _human(name, r.p_nominal[i])
        h1, _ = _human(name, r.p_identified[i])
        row = [name, unit, _fmt(h0), _fmt(h1), _fmt(h1 - h0), _std_cell(report, i)]
        if truth is not None:
            z = (r.p_identified[i] - truth[i]) / r.std[i] if r.identifiable[i] else float("nan")
            row.append(_fmt(z, 2))
        t.add_row(*row)
    return t


def identifiability_lines(report: IdentifyReport) -> list[str]:
    r = report.result
    ident = r.identifiability
    s = ident.singular_values
    lines = [
        f"Identifiability: {ident.n_free} free parameters, numerical rank {ident.rank}, "
        f"condition number {ident.condition_number:.4g} (column-scaled Jacobian), "
        f"singular values {s[0]:.4g} .. {s[-1]:.4g}, observability O1 {ident.observability_o1:.4g}",
    ]
    for w in ident.weak:
        combo = " ".join(f"{v:+.2f}*{n}" for n, v in w.loadings)
        lines.append(f"  weakest direction (s = {w.singular_value:.4g}): {combo}")
    if ident.unidentifiable:
        lines.append(
            f"  not identifiable from these postures ({len(ident.unidentifiable)}, std "
            f"unbounded): {', '.join(ident.unidentifiable)}"
        )
        for w in ident.null_directions[:5]:
            combo = " ".join(f"{v:+.2f}*{n}" for n, v in w.loadings[:6])
            more = f" and {len(w.loadings) - 6} more" if len(w.loadings) > 6 else ""
            lines.append(f"  unseen direction: {combo}{more}")
        if len(ident.null_directions) > 5:
            lines.append(f"  and {len(ident.null_directions) - 5} more unseen directions")
    pairs = r.strongly_correlated()
    if pairs:
        shown = ", ".join(f"{a}~{b} ({c:+.3f})" for a, b, c in pairs[:5])
        more = f" and {len(pairs) - 5} more" if len(pairs) > 5 else ""
        lines.append(f"  |correlation| > 0.95: {shown}{more}")
    return lines


def print_report(report: IdentifyReport, console: Console, *, parameters: bool = True) -> None:
    r = report.result
    counts = (
        f"{report.run.path}: {r.n_used} postures identified ({report.n_invalid} invalid, "
        f"{r.n_nonfinite} non-finite, {r.n_unassemblable} unassemblable left out), "
        f"{report.n_holdout} held out"
    )
    console.print(counts)
    ratio = " ".join(f"{v:.2f}" for v in r.residual_ratio)
    console.print(
        f"method {r.method}: {r.message} after {r.n_iterations} iterations, "
        f"{r.nfev} function evaluations, {r.elapsed_s:.3f} s; cost "
        f"{r.cost_history[0]:.4g} -> {r.cost_history[-1]:.4g}; residual / assumed noise {ratio}"
    )
    console.print(
        table_one(
            report.train.before,
            report.train.after,
            f"TABLE I  identification set (N = {report.train.after.n})",
        )
    )
    if report.holdout is not None:
        console.print(
            table_one(
                report.holdout.before,
                report.holdout.after,
                f"TABLE I  hold-out set (N = {report.holdout.after.n})",
            )
        )
    if parameters:
        console.print(parameter_table(report))
    for line in identifiability_lines(report):
        console.print(line, highlight=False)
