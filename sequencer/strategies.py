"""Where the postures come from: random, a grid in device coordinates, a file, or an optimal
design. Each is a pure function of the nominal geometry, the limits and its settings (and a seeded
generator), returning poses (N, 6) inside the subspace, or raising PlanError naming the campaign
key that cannot be met.

- random: seeded, spread over the subspace (`subspace.sample`), no two postures closer than
  `separation` in slider space;
- grid: rings of link tilt (6 k directions on ring k, alternate rings turned by half a step) at
  `lvdt_levels` fractions of the radial band and `phi_levels` values of phi, the platform tilted
  by half its limit towards X, Y, -X, -Y in turn (a level platform leaves 8 parameter
  combinations unobservable); the finest such grid that holds `count` postures inside, thinned
  evenly to `count`;
- file: the caller's postures, every row checked (`check_rows`);
- optimal: `candidates` random postures, of which `count` are chosen by D- or A-optimal design
  of the identification Jacobian at the nominal (`design`).
"""

from __future__ import annotations

import math

import numpy as np

from calib.geometry import Geometry
from calib.kinematics import inverse_kinematics
from sequencer.design import a_optimal, d_optimal, information_blocks
from sequencer.errors import PlanError
from sequencer.limits import Limits
from sequencer.subspace import Evaluation, evaluate, max_tilt, radial_band, sample, thin

STRATEGIES = ("random", "grid", "file", "optimal")
CRITERIA = ("d", "a")


def _too_small(got: int, count: int, separation: float, key: str = "postures.count") -> PlanError:
    if got == 0:
        return PlanError(
            key,
            "the measurement subspace is empty with these limits and margins "
            "(see workspace and workspace.model_error)",
        )
    what = "candidates" if key == "postures.candidates" else "postures"
    return PlanError(
        key,
        f"{count} {what} asked for, but the subspace holds only {got} postures "
        f"{separation * 1e3:g} mm apart in slider space (postures.min_separation); "
        "ask for fewer or widen the workspace",
    )


def random_postures(
    g: Geometry,
    limits: Limits,
    count: int,
    rng: np.random.Generator,
    separation: float,
    *,
    key: str = "postures.count",
    at_least: int | None = None,
) -> np.ndarray:
    """`count` seeded random postures (count, 6), no two closer than `separation` (max over the
    sliders, m). When the subspace cannot hold that many, returns as many as it holds if that is
    `at_least`, else raises PlanError (the subspace counts as full when a round of draws adds
    fewer than 1 % of the postures still missing)."""
    kept = np.empty((0, 6))
    for _ in range(30):
        need = count - len(kept)
        draw = sample(g, limits, max(2 * need, 256), rng)
        if len(draw) == 0:
            break
        pool = np.vstack([kept, draw])
        idx = thin(inverse_kinematics(g, pool), separation)
        added = len(idx) - len(kept)
        kept = pool[idx]
        if len(kept) >= count:
            return kept[:count]
        if added < max(1, need // 100):
            break
    if at_least is not None and len(kept) >= at_least:
        return kept
    raise _too_small(len(kept), at_least or count, separation, key)


def grid_postures(
    g: Geometry, limits: Limits, count: int, lvdt_levels: int, phi_levels: int
) -> np.ndarray:
    """`count` postures (count, 6) on a regular grid in device coordinates (see the module)."""
    t_max = max_tilt(g, limits)
    if t_max < 0:
        raise _too_small(0, count, 0.0)
    xi = (np.arange(lvdt_levels) + 0.5) / lvdt_levels
    phi_lim = math.radians(limits.phi_limit_deg)
    phis = np.linspace(-phi_lim, phi_lim, phi_levels) if phi_levels > 1 and phi_lim > 0 else [0.0]
    phis = np.asarray(phis)
    best = np.empty((0, 6))
    for k in range(1, 80):
        tilts, azs = [0.0], [0.0]
        for j in range(1, k + 1):
            n_az = 6 * j
            az = (np.arange(n_az) + 0.5 * (j % 2)) * 2 * math.pi / n_az
            tilts += [t_max * 0.999 * j / k] * n_az
            azs += list(az)
        t = np.repeat(np.array(tilts), len(xi) * len(phis))
        a = np.repeat(np.array(azs), len(xi) * len(phis))
        f = np.tile(np.repeat(xi, len(phis)), len(tilts))
        ph = np.tile(phis, len(tilts) * len(xi))
        lo, hi = radial_band(g, limits, t)
        r = lo + f * (hi - lo)
        st = np.sin(t)
        pos = r[:, None] * np.stack([st * np.cos(a), st * np.sin(a), np.cos(t)], axis=1)
        # the platform tilted by half its limit towards X, Y, -X, -Y in turn: a level platform
        # leaves 8 parameter combinations unobservable
        turn = (np.repeat(np.arange(len(tilts)), len(xi) * len(phis)) + np.arange(len(t))) % 4
        tilt_p = 0.5 * math.radians(limits.platform_tilt_deg)
        psi, theta = tilt_p * np.cos(turn * np.pi / 2), tilt_p * np.sin(turn * np.pi / 2)
        poses = np.column_stack([pos, np.round(psi, 15), np.round(theta, 15), ph])
        best = poses[evaluate(g, limits, poses).ok]
        if len(best) >= count:
            pick = np.floor(np.arange(count) * len(best) / count).astype(int)
            return best[pick]
    raise _too_small(len(best), count, 0.0)


def check_rows(g: Geometry, limits: Limits, poses: np.ndarray) -> Evaluation:
    """Every limit of the given postures, to refuse a file with a row outside (`Evaluation.ok`,
    `Evaluation.why`)."""
    return evaluate(g, limits, poses)


def optimal_postures(
    g: Geometry,
    limits: Limits,
    count: int,
    rng: np.random.Generator,
    *,
    candidates: int,
    criterion: str,
    separation: float,
    free: np.ndarray | None = None,
    prior: np.ndarray | None = None,
) -> np.ndarray:
    """`count` postures (count, 6) chosen from `candidates` random ones to maximise the
    identification's observability at the nominal. `free` (56,) masks the identified parameters;
    `prior` (n_free, n_free) is the information of postures already measured."""
    if criterion not in CRITERIA:
        raise PlanError("postures.criterion", f"expected one of {CRITERIA}, got {criterion!r}")
    if candidates < count:
        raise PlanError(
            "postures.candidates",
            f"{candidates} candidates cannot give {count} postures (postures.count)",
        )
    pool = random_postures(g, limits, candidates, rng, separation, at_least=count)
    blocks = information_blocks(g, pool, free)
    n_free = blocks.shape[2]
    if prior is None and 4 * count <= n_free:
        raise PlanError(
            "postures.count",
            f"{count} postures give {4 * count} equations for {n_free} parameters: "
            f"an optimal design needs at least {n_free // 4 + 1}",
        )
    choose = d_optimal if criterion == "d" else a_optimal
    return pool[np.sort(choose(blocks, count, prior=prior))]
