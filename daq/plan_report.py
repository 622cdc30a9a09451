"""`daq check`: the figures of a campaign's plan that a person judges it by, and how they print.

`plan_campaign` makes the plan of a resolved campaign at its nominal geometry (for an adaptive
campaign, the first stage and a preview of the second planned as if the intermediate
identification confirmed the nominal). `summarise` gathers the figures (pure data): counts, slider
travel, estimated duration, the identification's condition number, O1 and weakest parameter
combinations at the nominal, the nearest approach to every limit at the postures and along the
trajectories, and how many moves a straight Cartesian line would take out of the subspace.
`print_summary` renders them; `plan_table` is the posture table `--plan-out` writes.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from rich.console import Console
from rich.table import Table

from calib.statistics import Identifiability
from daq.campaign import Campaign
from daq.posture_file import posture_table
from sequencer import Plan, make_plan, plan_rest
from sequencer.design import identifiability, information_blocks
from sequencer.subspace import Evaluation
from sequencer.trajectory import cartesian_leaves


@dataclasses.dataclass(frozen=True)
class Approach:
    """The nearest approach to one limit: the worst value at the postures and along the moves
    (NaN where not evaluated), the limit, where the moves' worst lies, and the unit shown."""

    name: str
    postures: float
    moves: float
    limit: float
    where: str
    unit: str


@dataclasses.dataclass(frozen=True, eq=False)
class PlanSummary:
    campaign: Campaign
    plans: tuple[Plan, ...]
    preview: bool
    identifiability: Identifiability
    approaches: tuple[Approach, ...]
    cartesian_leaving: int
    n_moves: int
    travel: np.ndarray
    peak_speed: float
    durations: dict[str, float]
    elapsed_s: float

    @property
    def n_postures(self) -> int:
        return sum(len(p) for p in self.plans)


def plan_campaign(campaign: Campaign) -> tuple[tuple[Plan, ...], bool]:
    """The plan(s) of a campaign at its nominal, and whether the last one is a preview."""
    spec = campaign.plan_spec()
    first = make_plan(spec, campaign.nominal)
    if spec.adapt is None:
        return (first,), False
    return (first, plan_rest(spec, campaign.nominal, first)), True


def _worst(values: np.ndarray) -> tuple[float, int]:
    if values.size == 0 or not np.any(np.isfinite(values)):
        return math.nan, -1
    i = int(np.nanargmax(values))
    return float(values[i]), i


def _approaches(plans: tuple[Plan, ...]) -> tuple[Approach, ...]:
    """Worst values over every stage: postures (with their condition numbers), setpoints (and
    waypoints for the condition number)."""

    def cat(get, which: str) -> np.ndarray:
        out = []
        for p in plans:
            ev: Evaluation = p.check if which == "postures" else getattr(p.moves, which)
            out.append(get(ev))
        return np.concatenate(out) if out else np.empty(0)

    def where(index: int, which: str) -> str:
        if index < 0:
            return ""
        offset = 0
        for p in plans:
            mv = p.moves
            if which == "setpoint_check":
                n = mv.n_setpoints
                if index < offset + n:
                    k = int(mv.move_of_setpoint()[index - offset])
                    return f"move {k + 1}" + (f" ({p.stage})" if len(plans) > 1 else "")
            else:
                n = mv.n_waypoints
                if index < offset + n:
                    k = int(np.searchsorted(mv.waypoint_offsets, index - offset, "right") - 1)
                    return f"move {k + 1}" + (f" ({p.stage})" if len(plans) > 1 else "")
            offset += n
        return ""

    lim = plans[0].limits
    lvdt_range = plans[0].check.lvdt_range
    rows = []

    def lvdt(ev: Evaluation) -> np.ndarray:
        return np.maximum(np.abs(ev.lvdt_low), np.abs(ev.lvdt_high))

    specs = [
        ("LVDT reading, worst case", lvdt, lvdt_range - lim.lvdt_margin, 1e3, "mm"),
        ("LVDT reading, nominal", lambda ev: np.abs(ev.lvdt), lvdt_range, 1e3, "mm"),
        (
            "upper U-joint tilt, worst case",
            lambda ev: ev.tilt_upper,
            math.radians(lim.tilt_limit_deg),
            180 / math.pi,
            "deg",
        ),
        (
            "lower U-joint tilt, worst case",
            lambda ev: ev.tilt_lower,
            math.radians(lim.tilt_limit_deg),
            180 / math.pi,
            "deg",
        ),
        (
            "platform tilt",
            lambda ev: ev.platform_tilt,
            math.radians(lim.platform_tilt_deg),
            180 / math.pi,
            "deg",
        ),
        ("|phi|", lambda ev: ev.phi, math.radians(lim.phi_limit_deg), 180 / math.pi, "deg"),
    ]
    for name, get, limit, scale, unit in specs:
        pv, _ = _worst(cat(get, "postures"))
        mv, mi = _worst(cat(get, "setpoint_check"))
        rows.append(
            Approach(name, pv * scale, mv * scale, limit * scale, where(mi, "setpoint_check"), unit)
        )
    # strokes: the nearest distance to a stroke end (smaller is nearer); shown as distance
    margin = lim.stroke_margin

    def stroke(ev: Evaluation) -> np.ndarray:
        return -(np.min(ev.stroke_slack, axis=1) + margin)

    pv, _ = _worst(cat(stroke, "postures"))
    mv, mi = _worst(cat(stroke, "setpoint_check"))
    rows.append(
        Approach(
            "distance to a stroke end",
            -pv * 1e3,
            -mv * 1e3,
            margin * 1e3,
            where(mi, "setpoint_check"),
            "mm",
        )
    )
    pv, _ = _worst(cat(lambda ev: ev.condition, "postures"))
    wv, wi = _worst(cat(lambda ev: ev.condition, "waypoint_check"))
    rows.append(
        Approach("pose-Jacobian condition", pv, wv, lim.max_condition, where(wi, "waypoints"), "")
    )
    return tuple(rows)


def summarise(
    campaign: Campaign, plans: tuple[Plan, ...], preview: bool, elapsed: float
) -> PlanSummary:
    """The figures of the plan(s)."""
    free = plans[0].spec.postures.free
    poses = np.vstack([p.poses for p in plans])
    ident = identifiability(information_blocks(campaign.nominal, poses, free), free)
    leaving = sum(int(np.sum(cartesian_leaves(p.model, p.limits, p.path))) for p in plans)
    n_moves = sum(len(p.moves) for p in plans)
    travel = sum(p.moves.slider_travel(p.start_sliders) for p in plans)
    rate = plans[0].spec.motion.rate
    peak = max(
        float(np.max(p.moves.setpoint_speeds(p.start_sliders, rate), initial=0.0)) for p in plans
    )
    durations: dict[str, float] = {}
    for p in plans:
        for k, v in p.durations().items():
            durations[k] = durations.get(k, 0.0) + v
    return PlanSummary(
        campaign=campaign,
        plans=plans,
        preview=preview,
        identifiability=ident,
        approaches=_approaches(plans),
        cartesian_leaving=leaving,
        n_moves=n_moves,
        travel=np.asarray(travel),
        peak_speed=peak,
        durations=durations,
        elapsed_s=elapsed,
    )


def check_campaign(campaign: Campaign) -> PlanSummary:
    """Plan the campaign and summarise it (raises `sequencer.PlanError`)."""
    t0 = time.perf_counter()
    plans, preview = plan_campaign(campaign)
    return summarise(campaign, plans, preview, time.perf_counter() - t0)


def _duration(s: float) -> str:
    s = round(s)
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h} h {m:02d} min {sec:02d} s" if h else f"{m} min {sec:02d} s"


def _strategy(c: Campaign) -> str:
    p = c.spec.postures
    if p.strategy == "optimal":
        crit = {"d": "D-optimal", "a": "A-optimal"}[p.criterion]
        return f"optimal ({crit} from {p.candidates} candidates)"
    if p.strategy == "file":
        return f"file {p.file}"
    if p.strategy == "grid":
        return f"grid ({p.grid.lvdt_levels} LVDT levels, {p.grid.phi_levels} phi levels)"
    return "random"


def summary_lines(s: PlanSummary) -> list[str]:
    """The summary as lines of text (the table comes separately)."""
    c = s.campaign
    sp = c.spec
    lim = s.plans[0].limits
    me = lim.model_error
    g = c.nominal
    lines = [
        f"campaign {c.path} ({sp.campaign.name}): {s.n_postures} postures, seed {sp.postures.seed}",
        f"  strategy {_strategy(c)}, order {sp.postures.order}",
        f"  rig {c.rig.path} (backend {c.rig.spec.backend}), nominal {c.geometry_path} ({g.name})",
        f"subspace: LVDT +/-{g.lvdt_range * 1e3:.1f} mm less {lim.lvdt_margin * 1e3:g} mm, "
        f"U joints <= {lim.tilt_limit_deg:g} deg, platform tilt <= {lim.platform_tilt_deg:g} deg,",
        f"  |phi| <= {lim.phi_limit_deg:g} deg, strokes less {lim.stroke_margin * 1e3:g} mm, "
        f"pose-Jacobian condition <= {lim.max_condition:g},",
        f"  for a model error of {me.lateral * 1e3:g} mm lateral, "
        f"{me.vertical * 1e3:g} mm vertical, {me.orientation_deg:g} deg",
    ]
    if len(s.plans) > 1:
        rest = s.plans[1].limits.model_error
        lines += [
            f"adaptive: {len(s.plans[0])} postures first, an intermediate identification, then "
            f"{len(s.plans[1])} planned on the updated model",
            f"  for a model error of {rest.lateral * 1e3:g} mm lateral, "
            f"{rest.vertical * 1e3:g} mm vertical, {rest.orientation_deg:g} deg"
            + (" (here planned on the nominal: a preview)" if s.preview else ""),
        ]
    n_wp = sum(p.moves.n_waypoints for p in s.plans)
    n_sp = sum(p.moves.n_setpoints for p in s.plans)
    travel = " ".join(f"{v * 1e3:.0f}" for v in s.travel)
    d = s.durations
    settle = "window" if sp.settle.mode == "window" else "delay"
    ident = s.identifiability
    lines += [
        f"plan: {s.n_moves} moves, {n_wp} waypoints, {n_sp} setpoints at "
        f"{sp.motion.setpoint_rate:g} Hz, all checked and inside (planned in {s.elapsed_s:.2f} s)",
        f"  straight Cartesian lines between the same postures would leave the subspace on "
        f"{s.cartesian_leaving} moves",
        f"slider travel {np.sum(s.travel):.3f} m (per slider, mm: {travel}),",
        f"  peak speed {s.peak_speed * 1e3:.1f} mm/s (limit {sp.motion.slider_speed * 1e3:g})",
        f"estimated duration {_duration(d['total'])}: motion {_duration(d['motion'])}, "
        f"settle {_duration(d['settle'])} ({settle}), acquisition {_duration(d['acquire'])}",
        f"  at most {_duration(d['total_longest'])} if every posture settles only at the timeout",
        f"identification at the nominal: {ident.n_free} free parameters, rank {ident.rank}, "
        f"condition number {ident.condition_number:.4g}, O1 {ident.observability_o1:.4g}",
    ]
    for w in ident.weak:
        combo = " ".join(f"{v:+.2f}*{n}" for n, v in w.loadings)
        lines.append(f"  weak (s = {w.singular_value:.3g}): {combo}")
    return lines


def approach_table(s: PlanSummary) -> Table:
    t = Table(title="nearest approach to each limit", title_justify="left")
    for head in ("limit", "postures", "trajectories", "limit value", "nearest at"):
        t.add_column(head, justify="left" if head in ("limit", "nearest at") else "right")
    for a in s.approaches:
        t.add_row(
            a.name, _fmt(a.postures, a.unit), _fmt(a.moves, a.unit), _fmt(a.limit, a.unit), a.where
        )
    return t


def _fmt(v: float, unit: str) -> str:
    if not math.isfinite(v):
        return "-"
    return f"{v:.3g}" if unit == "" else f"{v:.2f} {unit}"


def print_summary(s: PlanSummary, console: Console) -> None:
    for line in summary_lines(s):
        console.print(line, highlight=False, soft_wrap=True)
    console.print(approach_table(s))


def plan_table(s: PlanSummary) -> str:
    """The postures of every stage in visiting order, CSV (readable as a posture file): the
    stage, the visit, the strategy's row, the pose, the slider positions (mm), the duration of the
    move that reaches it and the estimated arrival time (s, the second stage counted from the end
    of the first, without the intermediate identification)."""
    poses, cols = [], {k: [] for k in ("stage", "visit", "source_row")}
    sliders, arrive, move = [], [], []
    offset = 0.0
    for p in s.plans:
        poses.append(p.poses)
        cols["stage"] += [p.stage] * len(p)
        cols["visit"] += list(range(1, len(p) + 1))
        cols["source_row"] += list(p.source + 1)
        sliders.append(p.sliders)
        move.append(p.moves.duration[: len(p)])
        arrive.append(offset + p.arrival_times())
        offset += p.durations()["total"]
    lam = np.vstack(sliders) * 1e3
    extra: dict[str, np.ndarray] = {k: np.asarray(v) for k, v in cols.items()}
    for i in range(6):
        extra[f"slider{i + 1}_mm"] = lam[:, i]
    extra["move_s"] = np.concatenate(move)
    extra["arrival_s"] = np.concatenate(arrive)
    return posture_table(np.vstack(poses), extra)
