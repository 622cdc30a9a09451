"""The figures of the benchmarks: one record per measured figure, shared by every benchmark.

A benchmark collects `Figure`s in a `Figures` and, with `--json OUT`, writes them to OUT
(`Figures.write`, through the project's safe writer); `benchmarks/run_all.py` runs every
benchmark so, gathers their figures into `benchmarks/results.json` and prints one table.

A figure is a value with its unit; where the issue sets a goal, the goal (an operator and a
target, `Goal`) and whether the value meets it; where there is something to compare with, the
baseline's value and the ratio (what the ratio means is said in `ratio_means`: which is divided by
which, so that a reader never has to guess whether bigger is better); how it was measured
(`how`), the machine's load while it was (`load`) and a note (what limits a missed goal). A
figure that could not be measured keeps its place: `value` None, `missing` saying why, and met
false when it has a goal. No figure is left out because it misses its goal.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # run as a script from anywhere: the project's packages
    sys.path.insert(0, str(ROOT))

KIND = "hexdaq-bench-figures"

OPS = {
    "<=": lambda v, t: v <= t,
    ">=": lambda v, t: v >= t,
    "==": lambda v, t: v == t,
}


@dataclasses.dataclass(frozen=True)
class Goal:
    """A target for a figure: `value OP target` (OP one of <=, >=, ==)."""

    op: str
    target: float

    def __post_init__(self) -> None:
        if self.op not in OPS:
            raise ValueError(f"goal operator {self.op!r} not one of {sorted(OPS)}")

    def met(self, value: float | None) -> bool:
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return False
        return bool(OPS[self.op](value, self.target))

    def text(self, unit: str = "") -> str:
        return f"{self.op} {fmt(self.target)}" + (f" {unit}" if unit else "")


@dataclasses.dataclass
class Figure:
    """One measured figure (see the module docstring)."""

    name: str
    value: float | None
    unit: str = ""
    goal: Goal | None = None
    baseline: float | None = None
    baseline_name: str = ""
    ratio: float | None = None
    ratio_means: str = ""
    how: str = ""
    load: str = ""
    note: str = ""
    missing: str = ""
    benchmark: str = ""

    @property
    def met(self) -> bool | None:
        """True or false where there is a goal, None where there is none."""
        return None if self.goal is None else self.goal.met(self.value)

    def as_dict(self) -> dict[str, Any]:
        return {
            "benchmark": self.benchmark,
            "name": self.name,
            "value": _num(self.value),
            "unit": self.unit,
            "goal": None
            if self.goal is None
            else {"op": self.goal.op, "target": self.goal.target, "text": self.goal.text()},
            "baseline": _num(self.baseline),
            "baseline_name": self.baseline_name,
            "ratio": _num(self.ratio),
            "ratio_means": self.ratio_means,
            "met": self.met,
            "how": self.how,
            "load": self.load,
            "note": self.note,
            "missing": self.missing,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Figure:
        g = d.get("goal")
        return cls(
            name=d["name"],
            value=d.get("value"),
            unit=d.get("unit", ""),
            goal=None if g is None else Goal(g["op"], float(g["target"])),
            baseline=d.get("baseline"),
            baseline_name=d.get("baseline_name", ""),
            ratio=d.get("ratio"),
            ratio_means=d.get("ratio_means", ""),
            how=d.get("how", ""),
            load=d.get("load", ""),
            note=d.get("note", ""),
            missing=d.get("missing", ""),
            benchmark=d.get("benchmark", ""),
        )


def _num(x: float | None) -> float | None:
    """JSON has no NaN or infinity: such a value is written as null."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def fmt(x: float | None, digits: int = 3) -> str:
    """A number for the table: 3 significant digits, thousands separated, no exponent for the
    sizes these figures have."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    if abs(x) < 1e-9:  # zero within floating-point rounding (a slope of equal samples)
        return "0"
    a = abs(x)
    if a < 1e-4:
        return f"{x:.{digits - 1}e}"
    if a >= 10 ** (digits - 1):
        return f"{x:,.0f}"
    decimals = max(digits - 1 - math.floor(math.log10(a)), 0)
    return f"{x:.{min(decimals, 6)}f}"


def load_text() -> str:
    """The load average (1, 5, 15 min) of the machine now, with its CPU count."""
    one, five, fifteen = os.getloadavg()
    return f"load {one:.2f} {five:.2f} {fifteen:.2f} ({os.cpu_count()} CPUs)"


class Figures:
    """The figures of one benchmark run."""

    def __init__(self, benchmark: str) -> None:
        self.benchmark = benchmark
        self.figures: list[Figure] = []

    def add(self, name: str, value: float | None, unit: str = "", **kw: Any) -> Figure:
        """Add a figure; `goal` may be given as a `Goal` or as a tuple (op, target)."""
        goal = kw.pop("goal", None)
        if isinstance(goal, tuple):
            goal = Goal(*goal)
        if value is not None and not isinstance(value, bool):
            value = float(value)
        if kw.get("ratio") is None and value is not None and kw.get("baseline") is not None:
            b = float(kw["baseline"])
            if value != 0 and math.isfinite(b):
                kw["ratio"] = b / value
                kw.setdefault("ratio_means", "baseline / value")
        kw.setdefault("load", load_text())
        f = Figure(name, value, unit, goal, benchmark=self.benchmark, **kw)
        self.figures.append(f)
        return f

    def missing(self, name: str, why: str, unit: str = "", **kw: Any) -> Figure:
        """A figure that could not be measured: no value, the reason, met false if it has a goal."""
        return self.add(name, None, unit, missing=why, **kw)

    def document(self) -> dict[str, Any]:
        return {
            "kind": KIND,
            "benchmark": self.benchmark,
            "figures": [f.as_dict() for f in self.figures],
        }

    def write(self, path: str | Path, extra: dict[str, Any] | None = None) -> None:
        """Write the figures as JSON to `path` through the safe writer (a new file, or a previous
        figures file, which is replaced)."""
        doc = self.document()
        doc.update(extra or {})
        write_json(path, doc)


def is_figures_file(path: Path) -> bool:
    """Whether `path` holds figures written here (and may be replaced without asking)."""
    try:
        with open(path, "rb") as f:
            doc = json.loads(f.read(1 << 24).decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(doc, dict) and str(doc.get("kind", "")).startswith("hexdaq-bench")


def write_json(path: str | Path, doc: dict[str, Any], option: str = "--json") -> None:
    """`doc` as JSON to `path` by the project's safe writer: the path checked first (a new file,
    or a previous file of these benchmarks), then written to a temporary file and renamed."""
    from daq.safe_write import Output, check_outputs, write_text

    check_outputs([Output(path, option, replaces=is_figures_file)])
    write_text(path, json.dumps(doc, indent=1, allow_nan=False) + "\n")


def read_figures(path: str | Path) -> list[Figure]:
    doc = json.loads(Path(path).read_text())
    return [Figure.from_dict(d) for d in doc.get("figures", [])]


def table_rows(figures: list[Figure]) -> list[list[str]]:
    """The table's rows: figure, value, goal, baseline, ratio, met."""
    rows = []
    for f in figures:
        if f.value is None:
            value = f"not available: {f.missing}" if f.missing else "n/a"
        else:
            value = f"{fmt(f.value)} {f.unit}".strip()
        base = ""
        if f.baseline is not None:
            base = f"{fmt(f.baseline)} {f.unit}".strip()
            if f.baseline_name:
                base += f" ({f.baseline_name})"
        ratio = "" if f.ratio is None else f"{fmt(f.ratio)}x"
        met = {None: "-", True: "met", False: "NOT met"}[f.met]
        goal = "" if f.goal is None else f.goal.text(f.unit)
        rows.append([f.name, value, goal, base, ratio, met])
    return rows


def print_table(figures: list[Figure], title: str = "", console: Any = None) -> None:
    """The figures as a rich table on stdout."""
    from rich.console import Console
    from rich.table import Table

    console = console or Console(highlight=False, markup=False, width=200)
    table = Table(title=title or None, show_lines=False)
    for col, just in (
        ("figure", "left"),
        ("value", "right"),
        ("goal", "left"),
        ("baseline", "right"),
        ("ratio", "right"),
        ("met", "left"),
    ):
        table.add_column(col, justify=just, overflow="fold")
    for row in table_rows(figures):
        table.add_row(*row)
    console.print(table)


def markdown_table(figures: list[Figure]) -> str:
    """The same table in Markdown (for TABLE.md)."""
    lines = [
        "| benchmark | figure | value | goal | baseline | ratio | met |",
        "|---|---|---|---|---|---|---|",
    ]
    for f, row in zip(figures, table_rows(figures), strict=True):
        cells = [f.benchmark, *row]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines) + "\n"


def add_json_argument(parser: Any) -> None:
    parser.add_argument(
        "--json", type=Path, metavar="OUT", help="write the figures to OUT (JSON) as well"
    )


def finish(figures: Figures, json_path: Path | None) -> None:
    """End of a benchmark: the figures to `json_path` if given, and their table when it runs
    alone (run_all.py prints one table of every benchmark's figures instead)."""
    if not os.environ.get("HEXDAQ_BENCH_DRIVER"):
        print_table(figures.figures, title=f"figures of benchmarks/{figures.benchmark}.py")
    if json_path is not None:
        figures.write(json_path)
