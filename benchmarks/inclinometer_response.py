"""Does the inclinometer's own response limit Table I after calibration? Its readings given a
scale error and a cubic non-linearity, identified with the paper's model.

One synthetic campaign of the paper's kind (100 random postures of the default HexaSlide,
`errors = "paper"`, seed 1 by default, as `tests/test_paper_table1.py`); the recorded alpha and
beta are changed to a (1 + k) + c a^3 (k of opposite signs on the two axes), identified with the
paper's model (54 + 2 parameters, at most 400 evaluations), and Table I after calibration is
computed from the same changed readings, as the paper's Table I is computed from the readings
it had. Printed: RMS after calibration (x, y, z in mm, phi in deg), one row per setting, as a
Markdown table, with the solver's success. A comparable dual-axis servo inclinometer's data
sheet gives +/-0.25 % of full-scale output and a non-linearity of 0.01 % of its range (0.006 deg
on +/-30 deg); the settings go far beyond that on purpose. A few seconds.

What this does not model: a response that changes with temperature or time (the simulator's
`thermal_drift` has the zero's), or one that differs between campaigns.

Run: python benchmarks/inclinometer_response.py [--seed 1]
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from calib import IdentifyOptions, hexaslide, identify
from calib.evaluation import compare
from sim_devices import synthesize

TO_PAPER_UNITS = np.array([1e3, 1e3, 1e3, np.degrees(1.0)])
SETTINGS = [  # (scale error k of alpha, of beta; cubic coefficient c, 1/rad^2)
    (0.0, 0.0, 0.0),
    (0.01, -0.01, 0.0),
    (0.02, -0.02, 0.0),
    (0.05, -0.05, 0.0),
    (0.0, 0.0, 0.006),
    (0.0, 0.0, 0.03),
    (0.0, 0.0, 0.1),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    nominal = hexaslide()
    camp = synthesize(nominal, 100, args.seed, errors="paper")
    m0 = camp.measurements.subset(camp.valid)
    print("| scale error (alpha, beta) | cubic, at 20 deg | x (mm) | y (mm) | z (mm) | phi (deg) |")
    print("|---|---|---|---|---|---|")
    for ka, kb, c in SETTINGS:
        a, b = m0.alpha, m0.beta
        m = dataclasses.replace(m0, alpha=a * (1 + ka) + c * a**3, beta=b * (1 + kb) + c * b**3)
        r = identify(nominal, m, IdentifyOptions(max_nfev=400))
        rms = compare(nominal, r.identified, m).after.rms * TO_PAPER_UNITS
        cubic = f"{np.degrees(c * np.radians(20.0) ** 3):.3f} deg"
        note = "" if r.success else " (solver stopped at its limit)"
        print(
            f"| {100 * ka:+.0f} %, {100 * kb:+.0f} % | {cubic} | "
            + " | ".join(f"{v:.2f}" for v in rms[:3])
            + f" | {rms[3]:.3f}{note} |"
        )


if __name__ == "__main__":
    main()
