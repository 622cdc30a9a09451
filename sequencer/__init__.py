"""Posture planning and trajectories inside the measurement device's subspace.

A plan is a deterministic pure function of its settings and a geometry (`make_plan`): postures by
a strategy (random, grid, file, optimal), a short visiting order, moves interpolated in the
device's own coordinates with velocity- and acceleration-limited time laws, every posture,
waypoint and setpoint checked against the subspace with the margins a wrong nominal model needs.
Imports `calib` only.
"""

from sequencer.errors import PlanError
from sequencer.limits import Limits, ModelError
from sequencer.plan import (
    Adapt,
    Plan,
    PlanSpec,
    PostureRequest,
    Timing,
    compare_plans,
    make_plan,
    plan_rest,
)
from sequencer.trajectory import Motion, Moves

__all__ = [
    "Adapt",
    "Limits",
    "ModelError",
    "Motion",
    "Moves",
    "Plan",
    "PlanError",
    "PlanSpec",
    "PostureRequest",
    "Timing",
    "compare_plans",
    "make_plan",
    "plan_rest",
]
