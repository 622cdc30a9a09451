"""The event-loop lag monitor (daq/loop_lag.py): its arithmetic on given lags, and its report
file through the safe writer. No assertion on how late a real loop wakes."""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path

import pytest

from calib import InputError
from daq import loop_lag
from daq.loop_lag import BIN_S, LagMonitor
from drivers.stepped import SteppedLoop


def test_percentiles_max_and_counts_of_given_lags() -> None:
    m = LagMonitor(period_s=0.005, keep_worst=3)
    lags = [k * 1e-5 + 3e-6 for k in range(200)]  # 3 us to 1.993 ms, one in each 10 us bin
    for i, lag in enumerate(lags):
        m.record(lag, t_loop=100.0 + 0.005 * i, t_wall=1e9 + i)
    s = m.summary()
    assert s["kind"] == "hexdaq-loop-lag" and s["count"] == 200
    for key, q in (("p50_s", 0.5), ("p90_s", 0.9), ("p99_s", 0.99)):
        exact = sorted(lags)[math.ceil(q * 200) - 1]
        assert exact <= s[key] <= exact + BIN_S
    assert s["max_s"] == pytest.approx(lags[-1])
    assert s["mean_s"] == pytest.approx(sum(lags) / 200)
    assert s["late_count"] == sum(lag > 1e-3 for lag in lags)
    assert [w["lag_s"] for w in s["worst"]] == pytest.approx(sorted(lags)[-3:][::-1])
    assert s["worst"][0]["t_wall"] == 1e9 + 199
    # 200 wakes 5 ms apart: seconds 0 (t0 is the first due time) and 1 hold them all
    per = {sec: (n, mx) for sec, n, mx in s["per_second"]}
    assert sum(n for n, _ in per.values()) == 200
    assert max(mx for _, mx in per.values()) == pytest.approx(lags[-1])


def test_lags_beyond_the_histogram_are_kept_exactly_and_early_wakes_count_as_zero() -> None:
    m = LagMonitor()
    for lag in (-1e-9, 0.0, 0.25, 0.5):
        m.record(lag, t_loop=1.0, t_wall=2.0)
    assert m.percentile(0.5) <= BIN_S
    assert m.percentile(0.75) == 0.25
    assert m.percentile(1.0) == m.max == 0.5
    assert m.summary()["late_count"] == 2


def test_an_empty_monitor_reports_no_figures() -> None:
    s = LagMonitor().summary()
    assert s["count"] == 0 and s["p99_s"] is None and s["mean_s"] is None and s["worst"] == []
    json.dumps(s, allow_nan=False)


def _monitored(path: Path, monkeypatch: pytest.MonkeyPatch, loop_factory=None) -> dict:
    monkeypatch.setenv(loop_lag.ENV, str(path))

    async def main() -> None:
        m = loop_lag.from_environment([])
        assert m is not None
        await asyncio.sleep(0.03)
        m.finish()

    with asyncio.Runner(loop_factory=loop_factory) as runner:
        runner.run(main())
    return json.loads(path.read_text())


def test_the_report_is_written_and_replaces_only_a_previous_report(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "lag.json"
    doc = _monitored(out, monkeypatch)
    assert doc["kind"] == "hexdaq-loop-lag" and doc["count"] >= 0 and "skipped" not in doc
    _monitored(out, monkeypatch)  # a previous report is replaced
    other = tmp_path / "other.json"
    other.write_text('{"kind": "something else"}')
    monkeypatch.setenv(loop_lag.ENV, str(other))
    with pytest.raises(InputError, match="exists"):
        loop_lag.from_environment([])
    monkeypatch.setenv(loop_lag.ENV, str(out))
    with pytest.raises(InputError, match="input"):
        loop_lag.from_environment([out])
    assert not list(tmp_path.glob(".hexdaq-*"))


def test_unset_means_no_monitor(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(loop_lag.ENV, raising=False)
    assert loop_lag.from_environment([]) is None
    monkeypatch.setenv(loop_lag.ENV, "")
    assert loop_lag.from_environment([]) is None


def test_nothing_is_measured_on_the_stepped_clock(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    doc = _monitored(tmp_path / "lag.json", monkeypatch, loop_factory=SteppedLoop)
    assert doc["count"] == 0 and "stepped" in doc["skipped"]
