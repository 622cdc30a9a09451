"""Benchmark of the identifier: time and peak memory by campaign size, against the obvious way.

Prints, for synthetic campaigns of the default rig with Table-I-like errors, the wall time and the
peak memory (tracemalloc, which sees numpy's buffers) of `calib.identify` at 100, 1,000 and 10,000
postures for both methods, and the same 100-posture problem solved the obvious way: the same
weighted residuals, forward kinematics started from the commanded poses at every call, and
least_squares' own 2-point finite-difference Jacobian (as Matlab's lsqnonlin does by default),
with trust-region-reflective (lsqnonlin's algorithm) and with our dogbox solver.

Run: python benchmarks/identify.py [--sizes 100,1000,10000] [--ik-sizes 100,1000] [--repeat 3]
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import time
import tracemalloc

import numpy as np
from scipy.optimize import least_squares

from calib import (
    IdentifyOptions,
    ParameterSpace,
    SensorNoise,
    forward_kinematics,
    hexaslide,
    identify,
)
from calib.model import POSE4, computed_pose_jacobian, measured_pose4, pose_error_whitening
from calib.rotation import wrap_angle
from sim_devices import synthesize


def measure(fn):
    """(result, seconds, peak MiB) of one call."""
    tracemalloc.start()
    t0 = time.perf_counter()
    out = fn()
    dt = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return out, dt, peak / 2**20


def best_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def obvious_way(nominal, m, solver: str):
    """least_squares with a 2-point finite-difference Jacobian over the same weighted residuals."""
    space = ParameterSpace(nominal)
    p0 = space.to_vector(nominal)
    fk0 = forward_kinematics(nominal, m.joints, m.pose_cmd)
    _, jinv = computed_pose_jacobian(space, p0, nominal, fk0.poses)
    W = pose_error_whitening(nominal, m, jinv, SensorNoise())
    lo, hi = space.default_bounds(p0)

    def fun(p):
        g = space.to_geometry(p)
        fk = forward_kinematics(g, m.joints, m.pose_cmd)
        e = measured_pose4(g, m) - fk.poses[:, POSE4]
        e[:, 3] = wrap_angle(e[:, 3])
        return np.einsum("nij,nj->ni", W, e).ravel()

    sol = least_squares(
        fun,
        p0,
        jac="2-point",
        bounds=(lo, hi),
        method=solver,
        x_scale="jac",
        ftol=1e-10,
        xtol=1e-10,
        gtol=1e-10,
        max_nfev=200,
    )
    return sol


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--sizes", default="100,1000,10000")
    ap.add_argument(
        "--ik-sizes",
        default="100,1000",
        help="sizes for the ik-residual method (10000 takes about half a minute)",
    )
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    nominal = hexaslide()
    sizes = [int(s) for s in args.sizes.split(",")]
    ik_sizes = [int(s) for s in args.ik_sizes.split(",") if s]
    campaigns = {}
    for n in sorted(set(sizes) | set(ik_sizes)):
        camp = synthesize(nominal, int(n * 1.3), seed=n)  # about a fifth leave the LVDT range
        campaigns[n] = camp.measurements.subset(np.flatnonzero(camp.valid)[:n])

    print(
        f"{'method':<34}{'postures':>9}{'time s':>10}{'peak MiB':>10}{'iters':>7}{'us/posture':>12}"
    )
    fk_times = {}
    for method, method_sizes in (("fk", sizes), ("ik-residual", ik_sizes)):
        for n in method_sizes:
            m = campaigns[n]
            opt = IdentifyOptions(method=method)
            r, _, peak = measure(lambda m=m, opt=opt: identify(nominal, m, opt))
            t = best_time(lambda m=m, opt=opt: identify(nominal, m, opt), args.repeat)
            if method == "fk":
                fk_times[n] = (t, r)
            print(
                f"{method:<34}{n:>9}{t:>10.4f}{peak:>10.1f}{r.n_iterations:>7}{1e6 * t / n:>12.1f}"
            )

    n0 = sizes[0]
    m = campaigns[n0]
    ours, ours_r = fk_times[n0]
    for solver, label in (
        ("trf", "2-point FD, trf (as lsqnonlin)"),
        ("dogbox", "2-point FD, dogbox"),
    ):
        sol, t, peak = measure(lambda solver=solver: obvious_way(nominal, m, solver))
        dz = np.max(np.abs(sol.x - ours_r.p_identified) / ours_r.std)
        print(
            f"{label:<34}{n0:>9}{t:>10.4f}{peak:>10.1f}{sol.njev:>7}{1e6 * t / n0:>12.1f}"
            f"   {t / ours:6.1f}x slower; max |dp|/std vs ours {dz:.3f}"
        )
    if len(sizes) > 1:
        a, b = sizes[0], sizes[-1]
        ratio = fk_times[b][0] / fk_times[a][0]
        print(f"fk time ratio {b}/{a} postures: {ratio:.1f} (linear would be {b / a:.0f})")


if __name__ == "__main__":
    main()
