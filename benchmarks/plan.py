"""Benchmark of the planner: time to plan 100, 1,000 and 10,000 postures, every setpoint checked.

For the example campaign (examples/campaign.toml) with `postures.count` set to each size, prints
the time of each phase of `sequencer.make_plan`: drawing the postures, ordering them, and the
moves (waypoints, time laws, setpoints, the check of every waypoint and setpoint against the
subspace), with the number of setpoints, and the time per posture over N log N relative to the
smallest size (a flat figure means N log N growth). The random strategy is timed at every size;
the optimal strategy (whose exchange is a different cost) at the sizes given by --optimal-sizes.

Run: python benchmarks/plan.py [--sizes 100,1000,10000] [--optimal-sizes 100,1000] [--repeat 1]
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import math
import time
from pathlib import Path

from figures import Figures, add_json_argument, finish

from daq.campaign import load_campaign
from daq.overrides import parse_override
from sequencer import make_plan
from sequencer import plan as plan_module

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "campaign.toml"


class Phases:
    """Wall time spent in the planner's phases, by wrapping the functions `make_plan` calls."""

    def __init__(self) -> None:
        self.times: dict[str, float] = {}
        self.saved: list[tuple[str, object]] = []

    def wrap(self, name: str, label: str) -> None:
        fn = getattr(plan_module, name)
        self.saved.append((name, fn))

        def timed(*args, **kw):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kw)
            finally:
                self.times[label] = self.times.get(label, 0.0) + time.perf_counter() - t0

        setattr(plan_module, name, timed)

    def __enter__(self) -> Phases:
        self.wrap("_generate", "postures")
        self.wrap("shortest_order", "order")
        self.wrap("plan_moves", "moves")
        return self

    def __exit__(self, *exc: object) -> None:
        for name, fn in self.saved:
            setattr(plan_module, name, fn)


def run(strategy: str, n: int, repeat: int) -> dict[str, float]:
    c = load_campaign(
        EXAMPLE,
        [parse_override(f"postures.count={n}"), parse_override(f"postures.strategy={strategy}")],
    )
    spec = c.plan_spec()
    best: dict[str, float] | None = None
    for _ in range(repeat):
        with Phases() as ph:
            t0 = time.perf_counter()
            p = make_plan(spec, c.nominal)
            total = time.perf_counter() - t0
        figures = {"total": total, **ph.times, "setpoints": p.moves.n_setpoints}
        assert p.moves.setpoint_check.ok.all() and p.moves.waypoint_check.ok.all()
        if best is None or total < best["total"]:
            best = figures
    assert best is not None
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="100,1000,10000")
    ap.add_argument("--optimal-sizes", default="100,1000")
    ap.add_argument("--repeat", type=int, default=1)
    add_json_argument(ap)
    a = ap.parse_args()
    rows = [("random", int(s)) for s in a.sizes.split(",") if s]
    rows += [("optimal", int(s)) for s in a.optimal_sizes.split(",") if s]
    print(
        f"{'strategy':>8} {'postures':>8} {'total s':>8} {'draw s':>7} {'order s':>7} "
        f"{'moves s':>7} {'setpoints':>10} {'per N log N':>11}"
    )
    base: dict[str, float] = {}
    figs = Figures("plan")
    for strategy, n in rows:
        f = run(strategy, n, a.repeat)
        per = f["total"] / (n * math.log(n))
        base.setdefault(strategy, per)
        print(
            f"{strategy:>8} {n:>8} {f['total']:>8.2f} {f['postures']:>7.2f} {f['order']:>7.2f} "
            f"{f['moves']:>7.2f} {int(f['setpoints']):>10} {per / base[strategy]:>11.2f}"
        )
        figs.add(
            f"plan {n:,} postures ({strategy}), every setpoint checked",
            f["total"],
            "s",
            how=f"sequencer.make_plan on examples/campaign.toml, best wall of {a.repeat}; "
            f"{int(f['setpoints']):,} setpoints; time per N log N {per / base[strategy]:.2f} "
            "of that at the smallest size",
        )
    finish(figs, a.json)


if __name__ == "__main__":
    main()
