"""What the margins against a wrong nominal model cost in identifiability, and what they buy.

For the example campaign (100 postures, optimal and random) on the default rig, planned

- without margins for a model error (`workspace.model_error` zero: the LVDT margin alone),
- with the default margins (40 mm lateral, 5 mm vertical, 1 deg),
- adaptively: 25 postures with the default margins, an intermediate identification of their
  measurements on the true rig, the other 75 planned on the updated model with 3 mm / 0.3 deg,

prints the condition number and O1 of the identification Jacobian at the nominal, the predicted
RMS position error of the calibrated model (as in optimal_vs_random.py), and on the true rig of
the default simulated rig (the base 35 mm off, `sim_devices`) the share of planned postures whose
true platform is inside the device's range and tilt limits and the worst true LVDT reading and
U-joint tilt over every setpoint.

Run: python benchmarks/margins.py
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from calib import forward_kinematics, identify
from calib.rotation import euler_matrix
from daq.campaign import load_campaign
from daq.overrides import parse_override
from sequencer import Limits, make_plan, plan_rest
from sequencer.design import identifiability, information_blocks
from sequencer.strategies import random_postures
from sim_devices import ErrorModel, true_geometry
from sim_devices.synth import synthesize_at

sys.path.insert(0, str(Path(__file__).resolve().parent))
from figures import Figures, add_json_argument, finish
from optimal_vs_random import predicted

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "campaign.toml"
SETTINGS = {
    "no model-error margin": [
        "workspace.model_error.lateral=0",
        "workspace.model_error.vertical=0",
        "workspace.model_error.orientation_deg=0",
    ],
    "default margins": [],
    "adapt (25 + 75)": ["postures.adapt.enabled=true"],
}


def true_figures(truth, plans) -> tuple[float, float, float]:
    inside, n, lvdt, tilt = 0, 0, 0.0, 0.0
    for p in plans:
        for sliders, guess, count in (
            (p.sliders, p.poses, True),
            (p.moves.setpoint_sliders, p.moves.setpoint_poses, False),
        ):
            fk = forward_kinematics(truth, sliders, guess)
            x = fk.poses
            length = np.linalg.norm(x[:, :3], axis=1) - truth.L0
            u = x[:, :3] / np.linalg.norm(x[:, :3], axis=1)[:, None]
            zp = euler_matrix(x[:, 3], x[:, 4], x[:, 5])[:, :, 2]
            t = np.maximum(np.arccos(u[:, 2]), np.arccos(np.einsum("ni,ni->n", u, zp)))
            ok = fk.converged & (np.abs(length) <= truth.lvdt_range) & (t <= math.radians(20))
            if count:
                inside += int(np.sum(ok))
                n += len(ok)
            else:
                lvdt = max(lvdt, float(np.nanmax(np.abs(length))))
                tilt = max(tilt, float(np.nanmax(t)))
    return inside / n, lvdt, tilt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_json_argument(ap)
    a = ap.parse_args()
    figs = Figures("margins")
    print(
        f"{'plan':>22} {'strategy':>8} {'cond':>7} {'O1':>8} {'predicted um':>12} "
        f"{'true inside':>11} {'true |LVDT| mm':>14} {'true tilt deg':>13}"
    )
    for label, sets in SETTINGS.items():
        for strategy in ("optimal", "random"):
            c = load_campaign(
                EXAMPLE, [parse_override(t) for t in [*sets, f"postures.strategy={strategy}"]]
            )
            g, spec = c.nominal, c.plan_spec()
            truth = true_geometry(g, ErrorModel(), np.random.default_rng(c.rig.spec.sim.seed))
            first = make_plan(spec, g)
            plans = [first]
            if spec.adapt is not None:
                camp = synthesize_at(g, truth, first.poses, seed=5)
                m = camp.measurements.subset(camp.valid)
                plans.append(plan_rest(spec, identify(g, m).identified, first))
            poses = np.vstack([p.poses for p in plans])
            ident = identifiability(information_blocks(g, poses))
            hold = random_postures(g, Limits(), 200, np.random.default_rng(99), 0.002)
            inside, lvdt, tilt = true_figures(truth, plans)
            print(
                f"{label:>22} {strategy:>8} {ident.condition_number:>7.4g} "
                f"{ident.observability_o1:>8.4g} {predicted(g, poses, hold):>12.2f} "
                f"{inside * 100:>10.0f}% {lvdt * 1e3:>14.2f} {math.degrees(tilt):>13.2f}"
            )
            how = "100 postures of examples/campaign.toml; see benchmarks/margins.py"
            figs.add(f"{label}, {strategy}: condition number", ident.condition_number, how=how)
            figs.add(
                f"{label}, {strategy}: predicted RMS position error",
                predicted(g, poses, hold),
                "um",
                how=how,
            )
            figs.add(
                f"{label}, {strategy}: planned postures inside the true rig's range",
                100 * inside,
                "%",
                how=how,
            )
    finish(figs, a.json)


if __name__ == "__main__":
    main()
