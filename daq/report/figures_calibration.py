"""The identification's figures: the cost at every iteration (the paper's Fig. 4), the per-posture
errors before and after calibration for x, y, z and phi (Figs. 5 and 6), the singular-value
spectrum of the identification Jacobian.

Every number drawn comes from the `IdentifyReport` that `daq identify` makes
(`daq.identification_report.run_identification`): its cost history, its `Comparison`s of the
identification and hold-out sets, its identifiability. Nothing is computed here but units.
What these figures do not show: the tables (`daq.report.html`), the run's acquisition
(`daq.report.figures_run`).
"""

from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure

from calib.evaluation import Comparison
from calib.statistics import Identifiability
from daq.identification_report import IdentifyReport
from daq.report.render import AFTER, BEFORE, HOLDOUT, MUTED, render

# component: (index in the pose error, title, unit, factor, unit after, factor after)
COMPONENTS = {
    "x": (0, "errors along the X axis (the paper's Fig. 5)", "mm", 1e3, "um", 1e6),
    "y": (1, "errors along the Y axis", "mm", 1e3, "um", 1e6),
    "z": (2, "errors along the Z axis", "mm", 1e3, "um", 1e6),
    "phi": (
        3,
        "errors in rotation about the platform's z' axis, phi (the paper's Fig. 6)",
        "deg",
        180.0 / math.pi,
        "arcsec",
        180.0 / math.pi * 3600.0,
    ),
}


def cost_figure(report: IdentifyReport) -> bytes:
    """The weighted cost 0.5 sum r^2 at the nominal (iterate 0) and at every accepted iterate of
    the solver, on a log scale (the paper's Fig. 4)."""
    cost = np.asarray(report.result.cost_history, dtype=float)

    def draw(fig: Figure) -> None:
        ax = fig.subplots()
        it = np.arange(len(cost))
        ax.semilogy(it, cost, "o-", color=BEFORE)
        ax.set_xlabel("iterate (0: nominal parameters)")
        ax.set_ylabel("cost 0.5 sum r^2 (weighted residuals)")
        ax.set_title(
            f"Trend of the cost function: {cost[0]:.4g} at the nominal, {cost[-1]:.4g} after "
            f"{len(cost) - 1} iterates ({report.result.method})"
        )
        ax.set_xticks(it if len(it) <= 30 else ax.get_xticks())

    return render(3.6, draw)


def _errors(c: Comparison | None, k: int) -> tuple[np.ndarray, np.ndarray]:
    if c is None:
        return np.zeros(0), np.zeros(0)
    return c.errors_before[:, k], c.errors_after[:, k]


def error_figure(report: IdentifyReport, component: str) -> bytes:
    """Per-posture errors of one component before (dots) and after (crosses) calibration, as in
    the paper's Figs. 5 and 6, for the identification set and, to its right on a shaded band,
    the hold-out set; below, the errors after calibration alone on their own scale."""
    k, title, unit, factor, unit_after, factor_after = COMPONENTS[component]
    train_b, train_a = _errors(report.train, k)
    hold_b, hold_a = _errors(report.holdout, k)
    n_train, n_hold = len(train_b), len(hold_b)
    x_train = np.arange(1, n_train + 1)
    x_hold = np.arange(n_train + 1, n_train + n_hold + 1)

    def draw(fig: Figure) -> None:
        top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
        for ax in (top, bottom):
            ax.axhline(0.0, color="black", linewidth=0.8)
            if n_hold:
                ax.axvspan(n_train + 0.5, n_train + n_hold + 0.5, color=HOLDOUT, alpha=0.08)
        top.plot(x_train, train_b * factor, "o", ms=3.5, color=BEFORE, label="before (nominal)")
        top.plot(x_train, train_a * factor, "x", ms=4.5, color=AFTER, label="after calibration")
        if n_hold:
            top.plot(x_hold, hold_b * factor, "o", ms=3.5, color=BEFORE, mfc="none")
            top.plot(x_hold, hold_a * factor, "x", ms=4.5, color=AFTER)
            top.text(
                (n_train + 0.5 + n_train + n_hold + 0.5) / 2,
                1.0,
                "hold-out",
                transform=top.get_xaxis_transform(),
                ha="center",
                va="bottom",
                color=HOLDOUT,
            )
        top.set_ylabel(f"{component} error ({unit})")
        top.set_title(title, loc="left")
        top.legend(loc="best")
        bottom.plot(x_train, train_a * factor_after, "x", ms=4.5, color=AFTER)
        if n_hold:
            bottom.plot(x_hold, hold_a * factor_after, "x", ms=4.5, color=AFTER)
        bottom.set_ylabel(f"after ({unit_after})")
        bottom.set_xlabel(
            "posture of the identification set" + (" and of the hold-out set" if n_hold else "")
        )

    return render(4.6, draw)


def singular_value_figure(ident: Identifiability) -> bytes:
    """The singular values of the column-scaled identification Jacobian, largest first, on a log
    scale; the weakest combinations (listed in the page's table) in red, and the numerical rank's
    threshold where some singular value falls below it."""
    s = np.asarray(ident.singular_values, dtype=float)
    n_weak = len(ident.weak)

    def draw(fig: Figure) -> None:
        ax = fig.subplots()
        idx = np.arange(1, len(s) + 1)
        shown = np.where(s > 0, s, np.nan)
        ax.semilogy(idx, shown, "o-", ms=3.5, color=BEFORE)
        if n_weak:
            ax.semilogy(idx[-n_weak:], shown[-n_weak:], "o", ms=6, color=AFTER, label="weakest")
            ax.legend(loc="upper right")
        if ident.rank < len(s) and s.size and s[0] > 0:
            ax.axhline(1e-10 * s[0], color=MUTED, linestyle="--", linewidth=0.8)
        ax.set_xlabel("index of the singular value")
        ax.set_ylabel("singular value")
        ax.set_title(
            f"Singular values: {ident.n_free} free parameters, rank {ident.rank}, condition "
            f"number {ident.condition_number:.4g}, O1 {ident.observability_o1:.4g}"
        )

    return render(3.4, draw)
