"""Which of the simulator's effects accounts for how much of Table I after calibration.

Synthetic campaigns of the paper's kind (100 random postures of the default HexaSlide, the
paper's model: 54 + 2 parameters, `calib.identify` with its default evaluation limit unless
`--max-nfev` is given) on true rigs with the "paper" preset's geometric errors and: every effect,
none, each effect alone, every effect but one, every effect but the three of the legs. Printed:
RMS after calibration (x, y, z in mm, phi in deg), the mean over the seeds, one row per setting,
as the Markdown table of the README's "Which effect accounts for how much". About 6 minutes on
one core of a shared 2-core machine.

Run: python benchmarks/effects_breakdown.py [--seeds 1,2,3,4,5] [--max-nfev 100]
"""

from __future__ import annotations

import argparse

import numpy as np

from calib import IdentifyOptions, hexaslide, identify
from calib.evaluation import compare
from sim_devices import synthesize
from sim_devices.effects import EFFECTS, LEG_EFFECTS, Effects, preset

TO_PAPER_UNITS = np.array([1e3, 1e3, 1e3, np.degrees(1.0)])


def after_rms(fx: Effects, seed: int, max_nfev: int) -> np.ndarray:
    """RMS after calibration (mm, deg) of one campaign with these effects."""
    nominal = hexaslide()
    camp = synthesize(nominal, 100, seed, errors="paper", effects=fx)
    m = camp.measurements.subset(camp.valid)
    r = identify(nominal, m, IdentifyOptions(max_nfev=max_nfev))
    return compare(nominal, r.identified, m).after.rms * TO_PAPER_UNITS


def settings() -> list[tuple[str, Effects]]:
    paper = preset("paper").effects
    rows = [('all ("paper")', paper), ('none ("table1")', Effects())]
    rows += [(f"only {name}", paper.only(name)) for name in EFFECTS]
    rows += [(f"all but {name}", paper.without(name)) for name in EFFECTS]
    rows += [("all but the legs' three", paper.without(*LEG_EFFECTS))]
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--max-nfev", type=int, default=100)
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    print(f"RMS after calibration, mean of seeds {args.seeds}, max_nfev {args.max_nfev}\n")
    print("| effects | x (mm) | y (mm) | z (mm) | phi (deg) |")
    print("|---|---|---|---|---|")
    for label, fx in settings():
        rms = np.mean([after_rms(fx, s, args.max_nfev) for s in seeds], axis=0)
        cells = " | ".join(f"{v:.3f}" for v in rms)
        print(f"| {label} | {cells} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
