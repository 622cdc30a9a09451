"""The benchmarks' figures: goals judged, missing figures kept, written through the safe writer."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path

import pytest

from daq.safe_write import OutputError

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def figures():
    spec = importlib.util.spec_from_file_location("figures", ROOT / "benchmarks" / "figures.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("figures", module)
    spec.loader.exec_module(module)
    return module


def test_goals_judged_and_missing_figures_kept(figures) -> None:
    f = figures.Figures("demo")
    a = f.add("time", 1.2, "s", goal=("<=", 1.0), baseline=2.4)
    b = f.add("speed-up", 150.0, "x", goal=(">=", 100.0))
    c = f.add("informative", 3.0, "s")
    d = f.missing("replay", "command missing", "x", goal=(">=", 50.0))
    e = f.add("not a number", math.nan, "ms", goal=("<=", 1.0))
    assert (a.met, b.met, c.met, d.met, e.met) == (False, True, None, False, False)
    assert a.ratio == pytest.approx(2.0) and a.ratio_means == "baseline / value"
    rows = figures.table_rows(f.figures)
    assert [r[-1] for r in rows] == ["NOT met", "met", "-", "NOT met", "NOT met"]
    assert rows[3][1] == "not available: command missing"
    assert len(figures.markdown_table(f.figures).splitlines()) == 2 + len(f.figures)


def test_written_read_back_and_only_over_figures(figures, tmp_path: Path) -> None:
    f = figures.Figures("demo")
    f.add("lag p99", math.inf, "ms", goal=("<=", 1.0), note="no finite value")
    f.add("frames lost", 0, "frames", goal=("==", 0))
    out = tmp_path / "results.json"
    f.write(out)
    doc = json.loads(out.read_text())
    assert doc["kind"] == figures.KIND
    assert doc["figures"][0]["value"] is None and doc["figures"][0]["met"] is False
    back = figures.read_figures(out)
    assert [x.met for x in back] == [False, True]
    f.write(out)  # a previous figures file is replaced
    other = tmp_path / "notes.json"
    other.write_text('{"mine": true}\n')
    with pytest.raises(OutputError):
        f.write(other)
    assert other.read_text() == '{"mine": true}\n'
