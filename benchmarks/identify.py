"""Benchmark of the identifier: time and peak memory by campaign size, against least_squares.

For synthetic campaigns of the default rig with Table-I-like errors (exactly N valid postures),
prints for `calib.identify` at each size and method the best wall time and the best CPU time
(time.process_time) of --repeat runs, the peak memory of one more run under tracemalloc (which
sees numpy's buffers; timed runs are not traced), the iterations and the time per posture. Two
baselines are measured exactly the same way (same repetitions, best of the same count, the same
separate traced run for memory):

- `least_squares dogbox`: the previous solver, scipy's least_squares (dogbox) with the analytic
  Jacobian (IdentifyOptions(solver="dogbox")), at every fk size and the ik-residual sizes up to
  --dogbox-ik-max (at 10,000 postures its sparse ik-residual solve takes about half a minute);
- `2-point FD`: the same 100-posture weighted residuals solved the obvious way, forward
  kinematics started from the commanded poses at every call and least_squares' own 2-point
  finite-difference Jacobian (as Matlab's lsqnonlin does by default), with
  trust-region-reflective (lsqnonlin's algorithm) and with dogbox.

Then a table of the goals (issue 11): fk at 10,000 postures in <= 1 s; >= 100x faster than the
faster 2-point FD baseline at 100 postures; ik-residual linear in postures (time per posture at
the largest size at most 1.5 times that at 1,000); peak memory <= 500 MiB at 10,000. Wall time
on a machine shared with other work is inflated by the wait for a core: the load average is
printed, and CPU time is the figure to compare across runs.

Run: python benchmarks/identify.py [--sizes 100,1000,10000] [--ik-sizes 100,1000,10000]
     [--repeat 3] [--dogbox-ik-max 1000] [--json OUT.json]
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import cProfile
import dataclasses
import pstats
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np
from figures import Figures, add_json_argument, finish
from scipy.optimize import least_squares

from calib import (
    IdentifyOptions,
    ParameterSpace,
    SensorNoise,
    forward_kinematics,
    hexaslide,
    identify,
    pose_jacobian,
)
from calib.model import POSE4, measured_pose4, pose_error_whitening
from calib.rotation import wrap_angle
from sim_devices import synthesize

GOAL_FK_10K_S = 1.0
GOAL_FD_SPEEDUP = 100.0
GOAL_LINEARITY = 1.5
GOAL_PEAK_MIB = 500.0


@dataclasses.dataclass
class Timing:
    """Best wall and CPU seconds of `repeat` untraced runs, peak MiB of one traced run."""

    wall: float
    cpu: float
    peak_mib: float
    result: object


def timed(fns: dict[str, Callable[[], object]], repeat: int) -> dict[str, Timing]:
    """Time each fn the one way every figure here is timed (see the module docstring), in turns
    (one run of each per round) so that a figure and its baseline see the same machine load."""
    walls: dict[str, list[float]] = {k: [] for k in fns}
    cpus: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            walls[k].append(time.perf_counter() - t0)
            cpus[k].append(time.process_time() - c0)
    out = {}
    for k, fn in fns.items():
        tracemalloc.start()
        result = fn()
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        out[k] = Timing(min(walls[k]), min(cpus[k]), peak / 2**20, result)
    return out


def obvious_way(nominal, m, solver: str):
    """least_squares with a 2-point finite-difference Jacobian over the same weighted residuals."""
    space = ParameterSpace(nominal)
    p0 = space.to_vector(nominal)
    fk0 = forward_kinematics(nominal, m.joints, m.pose_cmd)
    jinv = np.linalg.inv(pose_jacobian(nominal, fk0.poses))
    W = pose_error_whitening(nominal, m, jinv, SensorNoise())
    lo, hi = space.default_bounds(p0)

    def fun(p):
        g = space.to_geometry(p)
        fk = forward_kinematics(g, m.joints, m.pose_cmd)
        e = measured_pose4(g, m) - fk.poses[:, POSE4]
        e[:, 3] = wrap_angle(e[:, 3])
        return np.einsum("nij,nj->ni", W, e).ravel()

    return least_squares(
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


def campaign(nominal, n: int):
    """Exactly n valid postures of a seeded synthetic campaign (about a fifth of the sampled
    postures leave the LVDT range and are dropped)."""
    camp = synthesize(nominal, int(n * 1.5) + 20, seed=n)
    rows = np.flatnonzero(camp.valid)[:n]
    if len(rows) < n:
        raise SystemExit(f"synthetic campaign gave only {len(rows)} valid postures of {n}")
    return camp.measurements.subset(rows)


def row(label: str, n: int, t: Timing, iters: object, extra: str = "") -> None:
    print(
        f"{label:<34}{n:>9}{t.wall:>10.4f}{t.cpu:>10.4f}{t.peak_mib:>10.1f}{iters!s:>7}"
        f"{1e6 * t.cpu / n:>12.1f}{extra}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--sizes", default="100,1000,10000", help="posture counts for the fk method")
    ap.add_argument(
        "--ik-sizes", default="100,1000,10000", help="posture counts for the ik-residual method"
    )
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per figure (best is kept)")
    ap.add_argument(
        "--dogbox-ik-max",
        type=int,
        default=1000,
        help="largest ik-residual size for the least_squares dogbox baseline",
    )
    add_json_argument(ap)
    args = ap.parse_args()
    nominal = hexaslide()
    sizes = [int(s) for s in args.sizes.split(",") if s]
    ik_sizes = [int(s) for s in args.ik_sizes.split(",") if s]
    campaigns = {n: campaign(nominal, n) for n in sorted(set(sizes) | set(ik_sizes))}
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(
        f"{'solver':<34}{'postures':>9}{'wall s':>10}{'CPU s':>10}{'peak MiB':>10}{'iters':>7}"
        f"{'CPU us/post':>12}"
    )
    ours: dict[tuple[str, int], Timing] = {}
    dogbox: dict[tuple[str, int], Timing] = {}
    for method, method_sizes in (("fk", sizes), ("ik-residual", ik_sizes)):
        for n in method_sizes:
            m = campaigns[n]
            solvers = ["auto"]
            if method == "fk" or n <= args.dogbox_ik_max:
                solvers.append("dogbox")
            opts = {k: IdentifyOptions(method=method, solver=k) for k in solvers}
            fns = {k: lambda m=m, opt=opt: identify(nominal, m, opt) for k, opt in opts.items()}
            times = timed(fns, args.repeat)
            a = ours[method, n] = times["auto"]
            r = a.result
            fell = not r.message.startswith("Gauss-Newton")
            fallback = f"   (fell back to least_squares: {r.message})" if fell else ""
            row(f"{method}, ours", n, a, r.n_iterations, fallback)
            if "dogbox" in times:
                t = dogbox[method, n] = times["dogbox"]
                rd = t.result
                dz = np.max(np.abs(rd.p_identified - r.p_identified)[rd.free] / rd.std[rd.free])
                extra = f"   {t.cpu / a.cpu:5.1f}x our CPU; max |dp|/std vs ours {dz:.1e}"
                row(f"{method}, least_squares dogbox", n, t, rd.n_iterations, extra)

    n0 = 100 if ("fk", 100) in ours else sizes[0]
    m0 = campaigns[n0]
    labels = {"trf": "2-point FD, trf (as lsqnonlin)", "dogbox": "2-point FD, dogbox"}
    fns = {"ours": lambda: identify(nominal, m0)}
    fns.update({k: lambda k=k: obvious_way(nominal, m0, k) for k in labels})
    times = timed(fns, args.repeat)  # ours timed again, in turns with the baselines
    base = times["ours"]
    row("fk, ours (in turns with FD)", n0, base, base.result.n_iterations)
    fd = {k: times[k] for k in labels}
    for solver, label in labels.items():
        t = fd[solver]
        dz = np.max(np.abs(t.result.x - base.result.p_identified) / base.result.std)
        row(
            label,
            n0,
            t,
            t.result.njev,
            f"   {t.wall / base.wall:6.1f}x slower (wall), {t.cpu / base.cpu:6.1f}x (CPU); "
            f"max |dp|/std vs ours {dz:.3f}",
        )
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")

    profile_text = ""
    if ("fk", 10000) in ours and ours["fk", 10000].wall > GOAL_FK_10K_S:
        profile_text = profile_fk(nominal, campaigns[10000])
        print("fk at 10,000 postures over its goal; " + profile_text)
    figs = Figures("identify")
    how_t = (
        "calib.identify on a synthetic campaign of exactly N valid postures; best of "
        f"{args.repeat} untraced runs (wall: perf_counter, CPU: process_time), in turns with "
        "its baseline; OPENBLAS_NUM_THREADS=1"
    )
    for method, method_sizes in (("fk", sizes), ("ik-residual", ik_sizes)):
        for n in method_sizes:
            t, d = ours[method, n], dogbox.get((method, n))
            goal = ("<=", GOAL_FK_10K_S) if method == "fk" and n == 10000 else None
            for kind in ("wall", "cpu"):
                figs.add(
                    f"{method}, {n:,} postures: {kind} time (best of {args.repeat})",
                    getattr(t, kind),
                    "s",
                    goal=goal,
                    baseline=None if d is None else getattr(d, kind),
                    baseline_name="least_squares dogbox, analytic J" if d is not None else "",
                    how=how_t,
                )
    if profile_text:
        for f in figs.figures:
            if f.name.startswith("fk, 10,000") and f.met is False:
                f.note = "where the time goes (cProfile of one more run): " + profile_text
    how_fd = (
        f"ours (fk, Gauss-Newton) and scipy least_squares with jac='2-point' over the same "
        f"weighted residuals, forward kinematics from the commanded poses at every call; best of "
        f"{args.repeat} untraced runs each, in turns"
    )
    profile_100 = ""
    if any(
        getattr(fd[k], kind) / getattr(base, kind) < GOAL_FD_SPEEDUP
        for k in labels
        for kind in ("wall", "cpu")
    ):
        profile_100 = profile_fk(nominal, m0)
        print(f"fk at {n0} postures, a speed-up goal missed; ours: " + profile_100)
    for solver in labels:
        for kind in ("wall", "cpu"):
            b, o = getattr(fd[solver], kind), getattr(base, kind)
            if b / o < GOAL_FD_SPEEDUP and profile_100:
                note = (
                    f"the goal needs ours at {1e3 * b / GOAL_FD_SPEEDUP:.1f} ms; where our time "
                    f"goes (cProfile of one more run): {profile_100}"
                )
            else:
                note = ""
            figs.add(
                f"fk, {n0} postures: speed-up over 2-point FD least_squares {solver} ({kind})",
                b / o,
                "x",
                goal=(">=", GOAL_FD_SPEEDUP),
                how=how_fd + f"; FD {b:.3f} s, ours {o:.4f} s",
                note=note,
            )
    ik_big = max(ik_sizes) if ik_sizes else 0
    if ("ik-residual", 1000) in ours and ik_big > 1000:
        a, b = ours["ik-residual", 1000], ours["ik-residual", ik_big]
        per = (b.cpu / ik_big) / (a.cpu / 1000)
        figs.add(
            f"ik-residual: CPU per posture at {ik_big:,} over that at 1,000 (1 = linear)",
            per,
            "",
            goal=("<=", GOAL_LINEARITY),
            how=f"best CPU times {a.cpu:.3f} s at 1,000 and {b.cpu:.3f} s at {ik_big:,}",
        )
        if per > GOAL_LINEARITY:
            opt = IdentifyOptions(method="ik-residual")
            p_small = profile_fk(nominal, campaigns[1000], options=opt, top=5)
            p_big = profile_fk(nominal, campaigns[ik_big], options=opt, top=5)
            figs.figures[-1].note = (
                f"where the time goes (cProfile of one more run of each): at 1,000 {p_small}; "
                f"at {ik_big:,} {p_big}"
            )
            print("ik-residual linearity missed; " + figs.figures[-1].note)
        ia, ib = a.result.n_iterations, b.result.n_iterations
        figs.add(
            f"ik-residual: CPU per posture and iteration at {ik_big:,} over that at 1,000",
            per * ia / ib,
            "",
            how=f"the same times over the solver's iterations: {ia} at 1,000, {ib} at {ik_big:,}",
            note="the goal's figure counts the iterations too; this one is the cost of one",
        )
    for method in ("fk", "ik-residual"):
        if (method, 10000) in ours:
            t = ours[method, 10000]
            d = dogbox.get((method, 10000))
            figs.add(
                f"{method}, 10,000 postures: peak memory",
                t.peak_mib,
                "MiB",
                goal=("<=", GOAL_PEAK_MIB),
                baseline=None if d is None else d.peak_mib,
                baseline_name="least_squares dogbox" if d is not None else "",
                how="tracemalloc peak of one more run of each (not among the timed runs)",
            )
    for solver in labels:
        figs.add(
            f"2-point FD least_squares {solver}, {n0} postures: peak memory",
            fd[solver].peak_mib,
            "MiB",
            how="tracemalloc peak of one more run (the same separate pass as ours)",
        )
    figs.add(
        f"fk, {n0} postures: peak memory",
        base.peak_mib,
        "MiB",
        how="tracemalloc peak of one more run (the same separate pass as the FD baselines)",
    )
    finish(figs, args.json)


def profile_fk(nominal, m, top: int = 8, options: IdentifyOptions | None = None) -> str:
    """cProfile of one identification (fk by default): the functions with the most own time."""
    prof = cProfile.Profile()
    prof.enable()
    identify(nominal, m) if options is None else identify(nominal, m, options)
    prof.disable()
    st = pstats.Stats(prof)
    total = st.total_tt
    rows = sorted(st.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:top]
    parts = []
    for (file, line, func), (_, ncalls, tt, ct, _) in rows:
        where = f"{Path(file).parent.name}/{Path(file).name}:{line}" if line else file
        parts.append(f"{func} ({where}) {tt:.3f} s own, {ct:.3f} s cum, {ncalls} calls")
    return f"{total:.2f} s profiled in all; largest own times: " + "; ".join(parts)


if __name__ == "__main__":
    main()
