"""The plan of a campaign: postures, their order, the moves between them, and how long it takes.

`make_plan(spec, model)` is a deterministic pure function of the plan's settings (`PlanSpec`, made
from the resolved campaign) and a geometry, so that a resumed run can rebuild the plan it recorded
and compare (`compare_plans`). With `spec.adapt`, it plans the first stage only: `adapt.count`
postures inside the subspace that the prior model error allows (which keeps them near the
subspace's centre), ending at the last of them; after those are measured and an intermediate
identification has updated the model, `plan_rest(spec, updated, first)` plans the remaining
postures with the smaller model error of `adapt.model_error`, starting where the robot stands.

Not modelled: the time a runtime spends outside the plan (connecting, operator pauses, retries).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from calib.geometry import Geometry
from calib.kinematics import forward_kinematics, inverse_kinematics
from calib.parameters import match_names
from calib.rigs import home_pose
from sequencer import strategies
from sequencer.design import information_blocks
from sequencer.errors import PlanError
from sequencer.limits import Limits, ModelError
from sequencer.order import shortest_order
from sequencer.subspace import Evaluation, evaluate
from sequencer.trajectory import Motion, Moves, plan_moves

ORDERS = ("shortest", "as-given")


@dataclasses.dataclass(frozen=True, eq=False)
class PostureRequest:
    """Which postures: `strategy` (random, grid, file, optimal), `count`, `seed`; `separation`
    (m, max over the sliders) between any two; `candidates` and `criterion` (d, a) for optimal;
    `lvdt_levels`, `phi_levels` for grid; `rows` (N, 6) the postures of a file; `order`
    (shortest, as-given); `fixed`: parameter name patterns the identification holds at nominal
    (they are left out of the observability)."""

    strategy: str = "optimal"
    count: int = 100
    seed: int = 1
    separation: float = 0.002
    candidates: int = 2000
    criterion: str = "d"
    lvdt_levels: int = 3
    phi_levels: int = 3
    rows: np.ndarray | None = None
    order: str = "shortest"
    fixed: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.strategy not in strategies.STRATEGIES:
            raise ValueError(f"postures.strategy must be one of {strategies.STRATEGIES}")
        if self.order not in ORDERS:
            raise ValueError(f"postures.order must be one of {ORDERS}")
        if self.count < 1:
            raise ValueError(f"postures.count must be at least 1, got {self.count}")

    @property
    def free(self) -> np.ndarray:
        """Mask (56,) of the parameters identified."""
        return ~match_names(self.fixed)


@dataclasses.dataclass(frozen=True)
class Timing:
    """How long a posture takes once reached: settle (`window`: at least `window` s of stable
    readings, at most `timeout` s; `delay`: a fixed `delay` s), then `acquire` s of sampling."""

    settle_mode: str = "window"
    window: float = 0.5
    timeout: float = 5.0
    delay: float = 1.0
    acquire: float = 0.5

    def settle(self) -> tuple[float, float]:
        """(expected, longest) settle time per posture, s: the window (the servo's transient dies
        out within it at the default speeds), or the timeout."""
        if self.settle_mode == "delay":
            return self.delay, self.delay
        return self.window, self.timeout


@dataclasses.dataclass(frozen=True)
class Adapt:
    """Two stages: `count` postures first, then the rest on a model known to `model_error`."""

    count: int = 25
    model_error: ModelError = dataclasses.field(
        default_factory=lambda: ModelError(0.003, 0.003, 0.3)
    )


@dataclasses.dataclass(frozen=True, eq=False)
class PlanSpec:
    """Everything a plan depends on besides the geometry."""

    postures: PostureRequest = dataclasses.field(default_factory=PostureRequest)
    limits: Limits = dataclasses.field(default_factory=Limits)
    motion: Motion = dataclasses.field(default_factory=Motion)
    timing: Timing = dataclasses.field(default_factory=Timing)
    return_home: bool = True
    adapt: Adapt | None = None


@dataclasses.dataclass(frozen=True, eq=False)
class Plan:
    """A plan: `poses` (N, 6) and `sliders` (N, 6) in visiting order, `source` (N,) each posture's
    row in the strategy's output (the file's row for `file`), `check` of every limit at the
    postures, the `moves` from `start` through every posture (and to `end`, home, when the
    campaign returns there). `stage` is `all`, or `first` / `rest` of an adaptive campaign; `limits`
    those of this stage; `model` the geometry it was planned on."""

    spec: PlanSpec
    stage: str
    model: Geometry
    limits: Limits
    start: np.ndarray
    end: np.ndarray | None
    poses: np.ndarray
    sliders: np.ndarray
    source: np.ndarray
    check: Evaluation
    moves: Moves

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def path(self) -> np.ndarray:
        """Start, postures and end (when the plan returns home), (K, 6)."""
        parts = [self.start[None], self.poses] + ([self.end[None]] if self.end is not None else [])
        return np.vstack(parts)

    @property
    def start_sliders(self) -> np.ndarray:
        return inverse_kinematics(self.model, self.start[None])[0]

    def durations(self) -> dict[str, float]:
        """Estimated seconds: motion, settle (expected and longest), acquisition, total."""
        settle, longest = self.spec.timing.settle()
        n = len(self)
        motion = float(np.sum(self.moves.duration))
        acquire = n * self.spec.timing.acquire
        return {
            "motion": motion,
            "settle": n * settle,
            "settle_longest": n * longest,
            "acquire": acquire,
            "total": motion + n * settle + acquire,
            "total_longest": motion + n * longest + acquire,
        }

    def arrival_times(self) -> np.ndarray:
        """Estimated time (N,) from the start of this plan at which each posture is reached."""
        settle, _ = self.spec.timing.settle()
        per = settle + self.spec.timing.acquire
        return np.cumsum(self.moves.duration[: len(self)]) + per * np.arange(len(self))


def _generate(
    spec: PlanSpec,
    g: Geometry,
    limits: Limits,
    count: int,
    rng: np.random.Generator,
    prior_poses: np.ndarray | None,
) -> np.ndarray:
    req = spec.postures
    if req.strategy == "random":
        return strategies.random_postures(g, limits, count, rng, req.separation)
    if req.strategy == "grid":
        return strategies.grid_postures(g, limits, count, req.lvdt_levels, req.phi_levels)
    if req.strategy == "optimal":
        prior = None
        if prior_poses is not None and len(prior_poses):
            b = information_blocks(g, prior_poses, req.free)
            prior = np.einsum("nki,nkj->ij", b, b)
        return strategies.optimal_postures(
            g,
            limits,
            count,
            rng,
            candidates=req.candidates,
            criterion=req.criterion,
            separation=req.separation,
            free=req.free,
            prior=prior,
        )
    rows = req.rows
    if rows is None or len(rows) == 0:
        raise PlanError("postures.file", "no postures given")
    check = strategies.check_rows(g, limits, rows)
    bad = np.flatnonzero(~check.ok)
    if len(bad):
        i = int(bad[0])
        more = f" ({len(bad)} rows in all)" if len(bad) > 1 else ""
        raise PlanError("postures.file", f"row {i + 1}: {check.why(i)}{more}", row=i + 1)
    return np.asarray(rows, dtype=float)


def _check_start(g: Geometry, limits: Limits, start: np.ndarray, what: str) -> None:
    ev = evaluate(g, limits, start[None])
    if not ev.ok[0]:
        raise PlanError(
            "workspace",
            f"the {what} posture is outside the subspace with these margins: {ev.why(0)}",
        )


def _build(
    spec: PlanSpec,
    g: Geometry,
    limits: Limits,
    stage: str,
    start: np.ndarray,
    end: np.ndarray | None,
    poses: np.ndarray,
    move_limits: Limits | None = None,
) -> Plan:
    lam = inverse_kinematics(g, poses)
    start_lam = inverse_kinematics(g, start[None])[0]
    if spec.postures.order == "shortest":
        order = shortest_order(
            lam, start_lam, spec.motion.speed, spec.motion.accel, closed=end is not None
        )
    else:
        order = np.arange(len(poses))
    poses, lam = poses[order], lam[order]
    path = np.vstack([start[None], poses] + ([end[None]] if end is not None else []))
    moves = plan_moves(g, move_limits or limits, spec.motion, path)
    return Plan(
        spec=spec,
        stage=stage,
        model=g,
        limits=limits,
        start=start,
        end=end,
        poses=poses,
        sliders=lam,
        source=order,
        check=evaluate(g, limits, poses, lam),
        moves=moves,
    )


def make_plan(spec: PlanSpec, model: Geometry) -> Plan:
    """The plan (or, with `spec.adapt`, its first stage) on `model`. Raises PlanError."""
    home = home_pose(model)
    limits = spec.limits
    _check_start(model, limits, home, "home")
    rng = np.random.default_rng([spec.postures.seed, 0])
    if spec.adapt is None:
        poses = _generate(spec, model, limits, spec.postures.count, rng, None)
        return _build(spec, model, limits, "all", home, home if spec.return_home else None, poses)
    k = spec.adapt.count
    if spec.postures.strategy == "file":
        raise PlanError("postures.adapt", "not available with strategy 'file'")
    if k >= spec.postures.count:
        raise PlanError(
            "postures.adapt.count",
            f"{k} leaves no posture for the second stage (postures.count = {spec.postures.count})",
        )
    poses = _generate(spec, model, limits, k, rng, None)
    return _build(spec, model, limits, "first", home, None, poses)


def plan_rest(spec: PlanSpec, updated: Geometry, first: Plan) -> Plan:
    """The second stage of an adaptive campaign on the `updated` model: the remaining postures,
    from where the first stage left the robot (its last slider positions, placed by forward
    kinematics of `updated`), with the limits' model error replaced by `adapt.model_error`."""
    if spec.adapt is None or first.stage != "first":
        raise ValueError("plan_rest continues the first stage of an adaptive plan")
    limits = spec.limits.with_model_error(spec.adapt.model_error)
    fk = forward_kinematics(updated, first.sliders, first.poses)
    if not fk.all_converged:
        raise PlanError("postures.adapt", "the updated model cannot place the first stage")
    start = fk.poses[-1]
    # the robot stands where the first stage left it: the platform-orientation limits (choices of
    # the plan, not the device's) are widened for the moves to include that pose
    here = evaluate(updated, limits, start[None])
    move_limits = dataclasses.replace(
        limits,
        platform_tilt_deg=max(
            limits.platform_tilt_deg, math.degrees(float(here.platform_tilt[0])) + 1e-9
        ),
        phi_limit_deg=max(limits.phi_limit_deg, math.degrees(float(here.phi[0])) + 1e-9),
    )
    _check_start(updated, move_limits, start, "last first-stage")
    rng = np.random.default_rng([spec.postures.seed, 1])
    count = spec.postures.count - spec.adapt.count
    poses = _generate(spec, updated, limits, count, rng, fk.poses)
    end = home_pose(updated) if spec.return_home else None
    return _build(spec, updated, limits, "rest", start, end, poses, move_limits)


def compare_plans(a: Plan, b: Plan) -> dict[str, float]:
    """Largest differences between two plans (m for sliders, s for times); empty when their
    shapes differ in a way that no tolerance can excuse (then the key `shape` is inf)."""
    if (
        a.poses.shape != b.poses.shape
        or a.moves.n_setpoints != b.moves.n_setpoints
        or a.stage != b.stage
    ):
        return {"shape": math.inf}
    return {
        "sliders": float(np.max(np.abs(a.sliders - b.sliders), initial=0.0)),
        "setpoints": float(
            np.max(np.abs(a.moves.setpoint_sliders - b.moves.setpoint_sliders), initial=0.0)
        ),
        "durations": float(np.max(np.abs(a.moves.duration - b.moves.duration), initial=0.0)),
    }
