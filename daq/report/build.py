"""The report's files from its content: every figure the content allows, rendered to PNG, and the
page that shows them, as a mapping of file names to bytes (nothing is written here).

Which figures: with an identification, `cost.png` (Fig. 4), `errors_x.png`, `errors_y.png`,
`errors_z.png`, `errors_phi.png` (Figs. 5 and 6, with y and z), `singular_values.png`; always
`shell.png`; where the run records them, `noise.png` (`/postures/std_*`), `settle.png`
(`/postures/settle_s`) and `events.png` (`/events`). `FILE_NAMES` lists every name a report can
have, so that the output can be checked before any work.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Callable

from daq.report import figures_calibration as fc
from daq.report import figures_run as fr
from daq.report.content import Content
from daq.report.html import Picture, page

log = logging.getLogger(__name__)

INDEX = "index.html"
# name: (alternative text, caption)
FIGURES: dict[str, tuple[str, str]] = {
    "cost.png": (
        "cost against iteration",
        "Fig. 4: the weighted cost at the nominal and at every accepted iterate (log scale).",
    ),
    **{
        f"errors_{comp}.png": (
            f"{comp} errors per posture before and after calibration",
            f"Errors in {comp} per posture: dots before calibration, crosses after"
            + {"x": " (the paper's Fig. 5).", "phi": " (the paper's Fig. 6)."}.get(comp, "."),
        )
        for comp in ("x", "y", "z", "phi")
    },
    "singular_values.png": (
        "singular values of the identification Jacobian",
        "Singular values of the column-scaled identification Jacobian; the weakest in red.",
    ),
    "shell.png": (
        "postures in the device's shell",
        "Postures in the device's shell: LVDT reading against tilt, positions from above and "
        "from the side between the shell's spheres; not-valid postures at their commanded "
        "position, in red.",
    ),
    "noise.png": (
        "noise of every channel per posture",
        "Standard deviation of each channel over each posture's acquisition window; the bar is "
        "the median.",
    ),
    "settle.png": (
        "settle time per posture",
        "Settle time of each posture (clock time from in-position to settled); retries noted.",
    ),
    "events.png": (
        "timeline of events",
        "Events in clock time: the runtime's fault, retry and pause decisions in red, driver "
        "health events in blue, and the times the postures were recorded.",
    ),
}
FILE_NAMES = (INDEX, *FIGURES)


def _renderers(c: Content) -> dict[str, Callable[[], bytes]]:
    out: dict[str, Callable[[], bytes]] = {}
    rep = c.identification
    if rep is not None:
        out["cost.png"] = lambda: fc.cost_figure(rep)
        for comp in ("x", "y", "z", "phi"):
            out[f"errors_{comp}.png"] = lambda comp=comp: fc.error_figure(rep, comp)
        out["singular_values.png"] = lambda: fc.singular_value_figure(rep.result.identifiability)
    out["shell.png"] = lambda: fr.shell_figure(c.run)
    cols = c.extras.columns
    if any(k.startswith("std_") for k in cols):
        out["noise.png"] = lambda: fr.noise_figure(cols)
    if "settle_s" in cols:
        out["settle.png"] = lambda: fr.settle_figure(
            cols["settle_s"], cols.get("retries"), c.run.valid, c.extras.quality or ()
        )
    if c.extras.events is not None:
        events = c.extras.events
        out["events.png"] = lambda: fr.events_figure(events, cols.get("t_clock"))
    return out


def png_size(data: bytes) -> tuple[int, int]:
    """Width and height of a PNG from its IHDR chunk."""
    width, height = struct.unpack(">II", data[16:24])
    return int(width), int(height)


def build(c: Content, software: str) -> dict[str, bytes]:
    """File name -> contents: the figures, then `index.html` (last: the page that refers to
    them is written after them)."""
    files: dict[str, bytes] = {}
    pictures = []
    for name, draw in _renderers(c).items():
        data = draw()
        files[name] = data
        alt, caption = FIGURES[name]
        w, h = png_size(data)
        pictures.append(Picture(name, w, h, alt, caption))
        log.debug("rendered %s (%d bytes)", name, len(data))
    files[INDEX] = page(c, pictures, software).encode("utf-8")
    return files
