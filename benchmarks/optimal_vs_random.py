"""Optimal against random postures at equal count, and how many random ones match N optimal ones.

For the default rig and a rig with vertical rails (`calib.hexaslide(rail_incline_deg=90)`), each
with the example campaign's limits and margins: N postures by `optimal` (D-optimal from 2000
candidates) and by `random`, measured on true rigs with Table-I-like errors (`sim_devices`,
one per truth seed, with the sensors' noise), identified (`calib.identify`, the paper's cost),
for every pair of a plan seed and a truth seed. Printed per strategy:

- cond, O1: condition number and observability O1 of the identification Jacobian at the nominal
  (median over the plans);
- hold-out RMS: Table I after calibration (x, y, z combined in um, phi in arcsec) on 200 other
  random postures of the same subspace, measured on the same true rig (noise included; median);
- model error: the calibrated model's platform position against the true rig's for the same
  slider positions at those hold-out postures (noise-free: only a simulation can tell), RMS over
  the postures and over all runs (it is mostly one weakly identified vertical offset per run, so
  it takes many runs to estimate);
- predicted: the same RMS predicted from the design alone, sqrt(mean trace(D C D^T)) with C the
  inverse information matrix and D = dX/dp at the hold-out postures, at the sensors' assumed
  noise (deterministic, so it ranks designs without the seeds' scatter).

Then random campaigns of growing size until the predicted model error is no larger than the
optimal campaign's (that count simulated like the others, as a check); and the D-efficiency
count N (det M_opt / det M_rand)^(1/56) (the random count whose information determinant
matches, since it grows linearly with the count).

Run: python benchmarks/optimal_vs_random.py [--postures 100] [--plans 4] [--truths 10]
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import math

import numpy as np
from figures import Figures, add_json_argument, finish

from calib import (
    Geometry,
    ParameterSpace,
    forward_kinematics,
    hexaslide,
    identify,
    inverse_kinematics,
)
from calib.evaluation import compare
from calib.model import computed_pose_jacobian
from sequencer import Limits, make_plan
from sequencer.design import identifiability, information_blocks
from sequencer.plan import PlanSpec, PostureRequest
from sequencer.strategies import random_postures
from sim_devices import ErrorModel, true_geometry
from sim_devices.synth import synthesize_at

RIGS = {
    "default": lambda: hexaslide(),
    "vertical rails": lambda: hexaslide(rail_incline_deg=90.0),
}


def postures(g: Geometry, strategy: str, n: int, seed: int) -> np.ndarray:
    spec = PlanSpec(postures=PostureRequest(strategy=strategy, count=n, seed=seed))
    return make_plan(spec, g).poses


def evaluate(g: Geometry, poses: np.ndarray, seed: int, holdout: np.ndarray) -> dict[str, float]:
    truth = true_geometry(g, ErrorModel(), np.random.default_rng(seed))
    camp = synthesize_at(g, truth, poses, seed=seed + 1000)
    m = camp.measurements.subset(camp.valid)
    r = identify(g, m)
    hold = synthesize_at(g, truth, holdout, seed=seed + 2000)
    cmp = compare(g, r.identified, hold.measurements.subset(hold.valid))
    lam = inverse_kinematics(g, holdout)
    true_pose = forward_kinematics(truth, lam, holdout).poses
    model_pose = forward_kinematics(r.identified, lam, holdout).poses
    model_err = np.sqrt(np.mean(np.sum((true_pose[:, :3] - model_pose[:, :3]) ** 2, axis=1)))
    rms = cmp.after.rms
    return {
        "valid": float(np.mean(camp.valid)),
        "hold_pos_um": float(np.sqrt(np.sum(rms[:3] ** 2)) * 1e6),
        "hold_phi_as": float(math.degrees(rms[3]) * 3600),
        "model_um": float(model_err * 1e6),
    }


def predicted(g: Geometry, poses: np.ndarray, holdout: np.ndarray) -> float:
    """Predicted RMS position error (um) of the calibrated model at the hold-out postures."""
    space = ParameterSpace(g)
    D, _ = computed_pose_jacobian(space, space.to_vector(g), g, holdout)
    b = information_blocks(g, poses)
    C = np.linalg.inv(np.einsum("nki,nkj->ij", b, b))
    return math.sqrt(np.einsum("nij,jk,nik->", D[:, :3], C, D[:, :3]) / len(holdout)) * 1e6


def logdet(g: Geometry, poses: np.ndarray) -> float:
    b = information_blocks(g, poses)
    return float(np.linalg.slogdet(np.einsum("nki,nkj->ij", b, b))[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--postures", type=int, default=100)
    ap.add_argument("--plans", type=int, default=4)
    ap.add_argument("--truths", type=int, default=10)
    add_json_argument(ap)
    a = ap.parse_args()
    figs = Figures("optimal_vs_random")
    n, seeds, truths = a.postures, range(1, a.plans + 1), range(1, a.truths + 1)
    for name, make in RIGS.items():
        g = make()
        holdout = random_postures(g, Limits(), 200, np.random.default_rng(99), 0.002)
        print(f"{name} rig, {n} postures, {a.plans} plans x {a.truths} true rigs")
        print(
            f"  {'strategy':>8} {'count':>6} {'cond':>7} {'O1':>8} {'hold-out um':>11} "
            f"{'arcsec':>7} {'model um':>8} {'predicted um':>12}"
        )
        pred = {}
        for strategy in ("optimal", "random"):
            runs, plans = [], []
            for s in seeds:
                poses = postures(g, strategy, n, s)
                ident = identifiability(information_blocks(g, poses))
                plans.append((ident.condition_number, ident.observability_o1))
                pred.setdefault(strategy, []).append(predicted(g, poses, holdout))
                runs += [evaluate(g, poses, 1000 * s + t, holdout) for t in truths]
            cond, o1 = np.median(plans, axis=0)
            hold = np.median([r["hold_pos_um"] for r in runs])
            phi = np.median([r["hold_phi_as"] for r in runs])
            model = math.sqrt(np.mean([r["model_um"] ** 2 for r in runs]))
            pred[strategy] = float(np.median(pred[strategy]))
            print(
                f"  {strategy:>8} {n:>6} {cond:>7.4g} {o1:>8.4g} {hold:>11.2f} {phi:>7.2f} "
                f"{model:>8.2f} {pred[strategy]:>12.2f}"
            )
            how = f"{a.plans} plans x {a.truths} true rigs, median (see the module docstring)"
            figs.add(f"{name} rig, {n} {strategy}: hold-out RMS position", hold, "um", how=how)
            figs.add(f"{name} rig, {n} {strategy}: model error RMS", model, "um", how=how)
        match = None
        for k in (1.5, 2.0, 2.5, 3.0, 4.0, 6.0, 8.0):
            m = int(k * n)
            p = float(
                np.median([predicted(g, postures(g, "random", m, s), holdout) for s in seeds])
            )
            print(f"  {'random':>8} {m:>6} {'':>7} {'':>8} {'':>11} {'':>7} {'':>8} {p:>12.2f}")
            if p <= pred["optimal"]:
                match = m
                break
        if match:
            runs = [
                evaluate(g, postures(g, "random", match, s), 1000 * s + t, holdout)
                for s in seeds
                for t in truths
            ]
            model = math.sqrt(np.mean([r["model_um"] ** 2 for r in runs]))
            hold = np.median([r["hold_pos_um"] for r in runs])
            print(f"  {'random':>8} {match:>6} {'':>7} {'':>8} {hold:>11.2f} {'':>7} {model:>8.2f}")
        scaled = n * (pred["random"] / pred["optimal"]) ** 2
        gain = [
            n
            * math.exp(
                (logdet(g, postures(g, "optimal", n, s)) - logdet(g, postures(g, "random", n, s)))
                / 56
            )
            for s in seeds
        ]
        said = f"{match}" if match else f"more than {int(8 * n)}"
        print(
            f"  random postures matching {n} optimal ones: {said} by the predicted model error "
            f"({scaled:.0f} scaling it as 1/sqrt(count)), {np.median(gain):.0f} by the "
            "D-efficiency"
        )
        figs.add(
            f"{name} rig: random postures matching {n} optimal (predicted model error)",
            match,
            "postures",
            how=f"random counts tried 1.5 to 8 x {n}; D-efficiency says {np.median(gain):.0f}",
            missing="" if match else f"more than {int(8 * n)}",
        )
    finish(figs, a.json)


if __name__ == "__main__":
    main()
