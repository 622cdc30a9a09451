"""Figures rendered headless: matplotlib's Agg canvas, no pyplot, no display, no global state.

`render(height, draw)` makes a figure of the report's width, lets `draw` fill it, and returns it as
PNG bytes; the same resolution, fonts and colours for every figure. What this does not do: choose
what a figure shows (`daq.report.figures_calibration`, `daq.report.figures_run`).
"""

from __future__ import annotations

import io
from collections.abc import Callable

import matplotlib
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

DPI = 100
WIDTH_IN = 9.0
RC = {
    "font.size": 9.0,
    "axes.titlesize": 10.0,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "legend.fontsize": 8.0,
}

BEFORE = "#1f77b4"  # nominal parameters: the paper's dots
AFTER = "#d62728"  # calibrated parameters: the paper's crosses
HOLDOUT = "#2ca02c"
MUTED = "#7f7f7f"


def render(
    height_in: float,
    draw: Callable[[Figure], None],
    *,
    left_in: float = 0.75,
    wspace: float = 0.3,
    hspace: float = 0.12,
) -> bytes:
    """PNG bytes of a figure `height_in` inches high that `draw` fills, its axes placed with
    fixed margins (`left_in` inches for the labels of the y axis; a layout engine would draw
    every figure twice), with no timestamp or software metadata, so the same figure gives the
    same bytes."""
    with matplotlib.rc_context(RC):
        fig = Figure(figsize=(WIDTH_IN, height_in), dpi=DPI)
        FigureCanvasAgg(fig)
        fig.subplots_adjust(
            left=left_in / WIDTH_IN,
            right=1.0 - 0.2 / WIDTH_IN,
            bottom=0.5 / height_in,
            top=1.0 - 0.35 / height_in,
            wspace=wspace,
            hspace=hspace,
        )
        draw(fig)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    return buf.getvalue()


def note(ax: Axes, text: str) -> None:
    """A line of grey text in the middle of an axes that has nothing to show."""
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color=MUTED)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.grid(False)
