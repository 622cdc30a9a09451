"""An opt-in event-loop lag monitor: how late the loop wakes a task that sleeps a fixed period.

Enabled by the environment variable `HEXDAQ_LOOP_LAG=PATH.json` (for `daq run`): a task sleeps
`PERIOD_S` (5 ms) at a time on the running loop and records, at each wake, how far past its due
time it woke, in the loop's own time. Anything that holds the loop (a long callback, a flush of
the recorder, the GIL held by another thread, the host not scheduling the process) shows up as
lag. When the command ends its figures are written to PATH through the safe writer: count,
mean, percentiles (p50, p90, p99, p99.9), max, the number of wakes more than 1 ms late, the
largest lags with their loop and wall times, and the largest lag and the wake count of each
second, for a benchmark to line up with what the process was doing.

Memory is bounded: lags go into a histogram of 10 us bins up to 100 ms (the percentiles are the
upper edges of their bins, at most 10 us high), lags beyond it are kept exactly. On a stepped
loop (`rig.sim.speed = "max"`) the loop's time is simulated and a timer always fires on time, so
nothing is measured (the file says why) and no timer is added to the loop.

What it does not tell: what held the loop; the lags' times are for lining up with other traces.
A wake is also late by the selector's timeout resolution (epoll rounds up to whole
milliseconds when other events wake the loop in between): measure an idle loop for the floor.
"""

from __future__ import annotations

import asyncio
import heapq
import json
import logging
import math
import os
import time
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

ENV = "HEXDAQ_LOOP_LAG"
KIND = "hexdaq-loop-lag"
PERIOD_S = 0.005
BIN_S = 10e-6
N_BINS = 10_000  # 10 us bins up to 100 ms
KEEP_WORST = 20
LATE_S = 1e-3


class LagMonitor:
    """Lags of a periodic sleeper (`record` holds the arithmetic; `start`/`stop` the task)."""

    def __init__(
        self,
        period_s: float = PERIOD_S,
        keep_worst: int = KEEP_WORST,
        *,
        report: Path | None = None,
    ) -> None:
        self.period_s = period_s
        self.report = report
        self.keep_worst = keep_worst
        self.bins = [0] * N_BINS
        self.beyond: list[float] = []  # lags past the histogram, exactly
        self.count = 0
        self.total = 0.0
        self.max = 0.0
        self.late = 0  # wakes more than LATE_S late
        self.worst: list[tuple[float, float, float]] = []  # min-heap of (lag, t_loop, t_wall)
        self.seconds: dict[int, list[float]] = {}  # second since start -> [wakes, max lag]
        self.t0: float | None = None  # loop time of the first wake's due time
        self.skipped: str | None = None
        self._task: asyncio.Task[None] | None = None

    # -- arithmetic -------------------------------------------------------------------------------
    def record(self, lag: float, t_loop: float, t_wall: float) -> None:
        """One wake `lag` seconds after its due time, at loop time `t_loop` (wall `t_wall`)."""
        lag = max(lag, 0.0)  # a timer may fire up to the clock's resolution early
        if self.t0 is None:
            self.t0 = t_loop - lag
        self.count += 1
        self.total += lag
        self.max = max(self.max, lag)
        self.late += lag > LATE_S
        k = int(lag / BIN_S)
        if k < N_BINS:
            self.bins[k] += 1
        else:
            self.beyond.append(lag)
        item = (lag, t_loop, t_wall)
        if len(self.worst) < self.keep_worst:
            heapq.heappush(self.worst, item)
        elif item > self.worst[0]:
            heapq.heapreplace(self.worst, item)
        sec = self.seconds.setdefault(int(t_loop - self.t0), [0, 0.0])
        sec[0] += 1
        sec[1] = max(sec[1], lag)

    def percentile(self, q: float) -> float:
        """The nearest-rank q-quantile (0 < q <= 1) of the lags, to the bin's upper edge (never
        above the largest lag); NaN before any wake."""
        if self.count == 0:
            return math.nan
        rank = max(1, math.ceil(q * self.count))
        seen = 0
        for k, n in enumerate(self.bins):
            seen += n
            if seen >= rank:
                return min((k + 1) * BIN_S, self.max)
        return sorted(self.beyond)[rank - seen - 1]

    def summary(self) -> dict[str, Any]:
        """The figures as a JSON-ready document (seconds)."""
        doc: dict[str, Any] = {"kind": KIND, "version": 1, "period_s": self.period_s}
        if self.skipped:
            doc["skipped"] = self.skipped
        doc.update(
            count=self.count,
            duration_s=self.count * self.period_s + self.total,
            mean_s=self.total / self.count if self.count else math.nan,
            p50_s=self.percentile(0.50),
            p90_s=self.percentile(0.90),
            p99_s=self.percentile(0.99),
            p999_s=self.percentile(0.999),
            max_s=self.max,
            late_count=self.late,
            late_threshold_s=LATE_S,
            resolution_s=BIN_S,
            t0_loop=self.t0,
            worst=[
                {"lag_s": lag, "t_loop": t, "t_wall": w}
                for lag, t, w in sorted(self.worst, reverse=True)
            ],
            per_second=[[s, int(n), m] for s, (n, m) in sorted(self.seconds.items())],
        )
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in doc.items()}

    # -- the task ---------------------------------------------------------------------------------
    def start(self) -> None:
        """Start sleeping on the running loop (nothing on a stepped loop: see the module)."""
        from drivers.stepped import stepped_loop

        if stepped_loop() is not None:
            self.skipped = "stepped clock: the loop's time is simulated, nothing measured"
            return
        self._task = asyncio.create_task(self._run(), name="loop-lag")

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            due = loop.time() + self.period_s
            await asyncio.sleep(self.period_s)
            now = loop.time()
            self.record(now - due, now, time.time())

    def stop(self) -> None:
        """Stop recording: the task is cancelled (no wake is recorded after this call)."""
        if self._task is not None:
            self._task.cancel()
            self._task = None

    def finish(self) -> None:
        """Stop, and write the report (if the monitor has one); a report that cannot be written
        is a warning: a diagnostic does not change a command's outcome."""
        self.stop()
        if self.report is None:
            return
        try:
            write_report(self, self.report)
        except Exception as exc:
            log.warning("%s: the loop-lag report was not written: %s", self.report, exc)


def is_lag_report(path: Path) -> bool:
    """Whether a file is a previous report of this monitor (which may then be replaced)."""
    try:
        with open(path, "rb") as f:
            doc = json.loads(f.read(1 << 22).decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(doc, dict) and doc.get("kind") == KIND


def from_environment(inputs: list[Path]) -> LagMonitor | None:
    """A started monitor when `HEXDAQ_LOOP_LAG` names a report (None when it is unset or
    empty); the path is checked first by the safe writer's rules (a new file, or a previous
    report of this monitor; not one of `inputs`): a refused path is bad input."""
    from daq.safe_write import Output, check_outputs

    raw = os.environ.get(ENV, "")
    if not raw:
        return None
    check_outputs([Output(raw, ENV, replaces=is_lag_report)], inputs=inputs)
    monitor = LagMonitor(report=Path(raw))
    monitor.start()
    return monitor


def write_report(monitor: LagMonitor, path: Path) -> None:
    """Write the monitor's figures to `path` through the safe writer."""
    from daq.safe_write import write_text

    write_text(path, json.dumps(monitor.summary(), indent=1) + "\n")
