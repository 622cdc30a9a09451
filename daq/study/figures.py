"""The study's figures (PNG, matplotlib's Agg canvas through `daq.report.render`):

- `holdout_rms.png`: the hold-out position RMS after calibration against the posture count, one
  line a strategy (median over the replicates, the band between the quartiles), one panel for
  each combination of rig, error setting, model extension and noise level;
- `error_sources.png`: the effect of each error source: for each of the error setting, the model
  extension, the noise level and the rig (those the grid varies; the error setting alone when it
  varies none), the hold-out position RMS before and after calibration for each of its values
  (median over the other dimensions' cells at the grid's largest posture count). A grid of
  `PRESET without EFFECT` settings shows what each effect costs.

Only the cells with a calibration (`results.calibrated`: converged or stopped at the identifier's
evaluation limit) are drawn; a panel without any says so.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from daq.report.render import AFTER, BEFORE, render
from daq.study.results import calibrated

HOLDOUT_FIGURE = "holdout_rms.png"
SOURCES_FIGURE = "error_sources.png"
FILE_NAMES = (HOLDOUT_FIGURE, SOURCES_FIGURE)
MAX_PANELS = 12
PANEL_KEYS = ("rig", "errors", "model_extension", "noise")
SOURCE_KEYS = ("errors", "model_extension", "noise", "rig")


def _ok(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in rows if calibrated(r)]


def _position(r: dict[str, Any], tag: str) -> float:
    return math.sqrt(sum(r[f"{tag}_{c}_mm"] ** 2 for c in "xyz"))


def _values(rows: Sequence[dict[str, Any]], key: str) -> list[Any]:
    seen: list[Any] = []
    for r in rows:
        if r[key] not in seen:
            seen.append(r[key])
    return seen


def holdout_figure(rows: Sequence[dict[str, Any]]) -> bytes:
    """PNG of the hold-out RMS against the posture count, by strategy (see the module)."""
    panels = list(itertools.product(*(_values(rows, k) for k in PANEL_KEYS)))[:MAX_PANELS]
    ok = _ok(rows)
    n_cols = min(3, len(panels))
    n_rows = math.ceil(len(panels) / n_cols)

    def draw(fig: Figure) -> None:
        for i, panel in enumerate(panels):
            rig, errors, extension, noise = panel
            ax = fig.add_subplot(n_rows, n_cols, i + 1)
            model = "paper's model" if extension == "none" else f"+{extension}"
            ax.set_title(f"{Path(rig).stem}, {errors}, {model}, noise x{noise:g}", fontsize=8)
            mine = [r for r in ok if tuple(r[k] for k in PANEL_KEYS) == panel]
            if not mine:
                ax.text(0.5, 0.5, "no calibration", ha="center", transform=ax.transAxes)
                continue
            for strategy in _values(rows, "strategy"):
                counts, mid, lo, hi = [], [], [], []
                for n in sorted({r["postures"] for r in mine}):
                    v = [
                        r["holdout_after_position_mm"]
                        for r in mine
                        if r["strategy"] == strategy and r["postures"] == n
                    ]
                    if v:
                        q = np.percentile(v, [25, 50, 75])
                        counts.append(n)
                        lo.append(q[0])
                        mid.append(q[1])
                        hi.append(q[2])
                if counts:
                    (line,) = ax.plot(counts, mid, marker="o", label=strategy)
                    ax.fill_between(counts, lo, hi, color=line.get_color(), alpha=0.2)
            ax.set_yscale("log")
            ax.set_xlabel("postures")
            if i % n_cols == 0:
                ax.set_ylabel("hold-out position RMS after, mm")
            ax.legend()

    return render(3.2 * n_rows + 0.4, draw, left_in=1.0, wspace=0.35, hspace=0.45)


def sources_figure(rows: Sequence[dict[str, Any]]) -> bytes:
    """PNG of the hold-out RMS before and after by error source (see the module): one panel of
    horizontal bars a dimension, one pair of bars a value."""
    dims = [d for d in SOURCE_KEYS if len(_values(rows, d)) > 1] or ["errors"]
    ok = _ok(rows)
    top = max((r["postures"] for r in ok), default=None)
    at_top = [r for r in ok if r["postures"] == top]
    sizes = [len(_values(rows, d)) for d in dims]
    heights = [0.4 * n + 0.9 for n in sizes]

    def draw(fig: Figure) -> None:
        axes = fig.subplots(len(dims), 1, squeeze=False, height_ratios=heights)[:, 0]
        for ax, dim in zip(axes, dims, strict=True):
            ax.set_title(f"by {dim}, {top} postures" if top else f"by {dim}")
            values = _values(rows, dim)
            if not at_top:
                ax.text(0.5, 0.5, "no calibration", ha="center", transform=ax.transAxes)
                continue
            y = np.arange(len(values))
            for shift, tag, colour, label in (
                (-0.2, "holdout_before", BEFORE, "before"),
                (0.2, "holdout_after", AFTER, "after"),
            ):
                med = [
                    float(np.median([_position(r, tag) for r in at_top if r[dim] == v] or [np.nan]))
                    for v in values
                ]
                ax.barh(y + shift, med, height=0.4, color=colour, label=label)
            ax.set_yticks(y, [_label(v) for v in values])
            ax.invert_yaxis()
            ax.set_xscale("log")
            ax.legend(loc="lower right")
        axes[-1].set_xlabel("hold-out position RMS (median), mm")

    return render(sum(heights) + 0.6, draw, left_in=3.1, hspace=0.6)


def _label(v: Any) -> str:
    text = Path(v).stem if isinstance(v, str) and v.endswith(".toml") else str(v)
    return text


def figures(rows: Sequence[dict[str, Any]]) -> dict[str, bytes]:
    """Every figure of the study by file name."""
    return {HOLDOUT_FIGURE: holdout_figure(rows), SOURCES_FIGURE: sources_figure(rows)}
