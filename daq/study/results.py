"""A study's table: one row a cell, in grid order, as CSV and as JSON.

Columns (`task.columns()`): the cell's settings (`index`, `rig`, `errors`, `model_extension`,
`strategy`, `postures`, `noise`, `replicate`), its `status` (`ok`, or why there is no
calibration), the posture counts (valid, used by the identification, hold-out), the RMS of
Table I before and after calibration on the campaign's postures and on the hold-out postures
(x, y, z in mm, phi in degrees), the hold-out position RMS after calibration (mm, the root of
the three components' squares), the identification Jacobian's condition number, rank and free
parameters, the iterations, and the cell's elapsed time (s, the only figure that varies from
run to run).

Numbers are written exactly (`repr` of the float, which reads back to the same value); a figure
that does not exist (no calibration) is empty in CSV and null in JSON.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from typing import Any

import numpy as np

from daq.study.task import columns

FORMAT = "hexdaq-study"
FORMAT_VERSION = 1
VARYING = ("elapsed_s",)
DESIGN_KEYS = ("rig", "errors", "model_extension", "noise", "strategy", "postures")


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def to_csv(rows: Sequence[dict[str, Any]]) -> str:
    """The table as CSV text, a header line and one line a cell."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = columns()
    w.writerow(cols)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in cols])
    return buf.getvalue()


def to_json(rows: Sequence[dict[str, Any]], settings: dict[str, Any], summary: dict) -> str:
    """The table as a JSON document: the study's resolved settings, the columns, the rows and the
    run's summary (workers, wall time, campaigns per second)."""
    doc = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "study": settings,
        "run": summary,
        "columns": columns(),
        "rows": [[r.get(c) for c in columns()] for r in rows],
    }
    return json.dumps(doc, indent=1, allow_nan=False) + "\n"


def comparable(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows without the figures that vary from run to run (the elapsed time), for checking
    that two runs of a study gave the same table."""
    return [{k: v for k, v in r.items() if k not in VARYING} for r in rows]


def calibrated(row: dict[str, Any]) -> bool:
    """True if the cell has a calibration: converged (`status` ok), or stopped by the
    identifier's evaluation limit with an estimate (`not converged`), which is kept, as a
    campaign on the rig would keep it."""
    return row.get("holdout_after_position_mm") is not None


def by_design(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The study's answer in short: for each rig, error setting, model extension, noise level,
    strategy and posture count (in grid order), how many of its replicates were calibrated (and
    of those, how many converged) and the median and the upper quartile of their hold-out
    position RMS after calibration (mm)."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        key = tuple(r[k] for k in DESIGN_KEYS)
        groups.setdefault(key, []).append(r)
    out = []
    for key, members in groups.items():
        ok = [r["holdout_after_position_mm"] for r in members if calibrated(r)]
        q = np.percentile(ok, [50, 75]) if ok else [None, None]
        out.append(
            {
                **dict(zip(DESIGN_KEYS, key, strict=True)),
                "calibrated": len(ok),
                "converged": sum(r["status"] == "ok" for r in members),
                "replicates": len(members),
                "median_mm": None if q[0] is None else float(q[0]),
                "q75_mm": None if q[1] is None else float(q[1]),
            }
        )
    return out
