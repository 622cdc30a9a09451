"""The second stage of an adaptive campaign (`postures.adapt`): an intermediate identification on
the first stage's valid postures, then the remaining postures planned on the updated model.

The identification uses the campaign's `[identify]` method, fixed parameters and loss, on every
valid first-stage posture (no hold-out), from the nominal geometry. It is deterministic: a
resumed run computes the same updated model from the same recorded postures, and so the same
second stage, which `daq run --resume` checks against the one the run recorded.

Not done here: a second stage that adapts again (one intermediate identification only), or an
identification that fails (IdentificationError: the caller stops the run).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from calib import Geometry, IdentifyOptions, Measurements, identify
from sequencer.plan import Plan, plan_rest


def first_stage_measurements(rows: list[dict[str, Any]]) -> tuple[Measurements, np.ndarray]:
    """Measurements and validity of posture rows (as the runtime records them)."""
    return (
        Measurements(
            np.array([r["joints"] for r in rows], dtype=float).reshape(-1, 6),
            np.array([r["lvdt"] for r in rows], dtype=float),
            np.array([r["alpha"] for r in rows], dtype=float),
            np.array([r["beta"] for r in rows], dtype=float),
            np.array([r["phi"] for r in rows], dtype=float),
            np.array([r["pose_cmd"] for r in rows], dtype=float).reshape(-1, 6),
        ),
        np.array([bool(r["valid"]) for r in rows]),
    )


def updated_model(campaign: Any, m: Measurements, valid: np.ndarray) -> Geometry:
    """The intermediate identification's geometry (raises IdentificationError)."""
    s = campaign.spec.identify
    options = IdentifyOptions(method=s.method, fixed=tuple(s.fix), loss=s.loss)
    rows = np.flatnonzero(valid)
    return identify(campaign.nominal, m.subset(rows), options).identified


def second_stage(campaign: Any, first: Plan, m: Measurements, valid: np.ndarray) -> Plan:
    """The rest of the campaign, planned on the model identified from the first stage (raises
    IdentificationError or PlanError)."""
    return plan_rest(campaign.plan_spec(), updated_model(campaign, m, valid), first)
