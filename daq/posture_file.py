"""A posture file (CSV): one posture a row, x, y, z in mm and psi, theta, phi in degrees.

The header names the columns, in any order: `x_mm, y_mm, z_mm, psi_deg, theta_deg, phi_deg` (or
the bare `x, y, z, psi, theta, phi` in the same units); other columns are ignored, so that the
posture table `daq check --plan-out` writes can be read back. Blank lines and lines starting with
`#` are skipped. Every cell must be a finite number; errors name the file, the row (counted from
1 after the header) and its line.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from pathlib import Path

import numpy as np

from calib.errors import InputError
from calib.files import read_text

COLUMNS = ("x_mm", "y_mm", "z_mm", "psi_deg", "theta_deg", "phi_deg")
KEY = "postures.file"


@dataclasses.dataclass(frozen=True, eq=False)
class PostureFile:
    """The postures (N, 6) of a file in SI units (m, rad), and the line of each row."""

    path: Path
    poses: np.ndarray
    lines: np.ndarray

    def where(self, row: int) -> str:
        """`row R (line L)` for a row counted from 1."""
        return f"row {row} (line {int(self.lines[row - 1])})"


def _columns(header: list[str], path: Path, line: int) -> list[int]:
    names = [h.strip().lower() for h in header]
    out = []
    for col in COLUMNS:
        bare = col.rsplit("_", 1)[0]
        hits = [i for i, n in enumerate(names) if n in (col, bare)]
        if not hits:
            raise InputError(
                str(path),
                f"line {line}",
                f"header {','.join(header)!r} has no column {col} (expected {', '.join(COLUMNS)})",
            )
        if len(hits) > 1:
            raise InputError(str(path), f"line {line}", f"header names {col} twice")
        out.append(hits[0])
    return out


def read_postures(path: str | Path) -> PostureFile:
    """Read and check a posture file."""
    path = Path(path)
    text = read_text(path, KEY)
    rows: list[list[float]] = []
    lines: list[int] = []
    cols: list[int] | None = None
    width = 0
    for lineno, raw in enumerate(io.StringIO(text), start=1):
        if not raw.strip() or raw.lstrip().startswith("#"):
            continue
        cells = next(csv.reader([raw]))
        if cols is None:
            cols = _columns(cells, path, lineno)
            width = len(cells)
            continue
        where = f"row {len(rows) + 1} (line {lineno})"
        if len(cells) != width:
            raise InputError(str(path), where, f"has {len(cells)} columns, the header {width}")
        values = []
        for name, i in zip(COLUMNS, cols, strict=True):
            try:
                v = float(cells[i])
            except ValueError:
                raise InputError(
                    str(path), where, f"{name}: {cells[i]!r} is not a number"
                ) from None
            if not math.isfinite(v):
                raise InputError(str(path), where, f"{name}: {cells[i]!r} is not finite")
            values.append(v)
        rows.append(values)
        lines.append(lineno)
    if cols is None:
        raise InputError(str(path), KEY, f"is empty; expected a header {','.join(COLUMNS)}")
    if not rows:
        raise InputError(str(path), KEY, "has a header but no postures")
    arr = np.array(rows)
    poses = np.column_stack([arr[:, :3] * 1e-3, np.radians(arr[:, 3:])])
    return PostureFile(path, poses, np.array(lines))


def posture_table(poses: np.ndarray, extra: dict[str, np.ndarray] | None = None) -> str:
    """CSV text of poses (N, 6) in the file's units, with `extra` columns after them (already in
    the unit their name says)."""
    extra = extra or {}
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([*COLUMNS, *extra])
    mm = poses[:, :3] * 1e3
    deg = np.degrees(poses[:, 3:])
    cols = [np.asarray(v) for v in extra.values()]
    for i in range(len(poses)):
        cells = [f"{v:.6f}" for v in mm[i]] + [f"{v:.8f}" for v in deg[i]]
        cells += [_cell(c[i]) for c in cols]
        w.writerow(cells)
    return buf.getvalue()


def _cell(v: object) -> str:
    if isinstance(v, float | np.floating):
        return f"{float(v):.6f}"
    return str(v)
