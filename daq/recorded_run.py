"""The campaign and plan a run file of `daq run` records, read back and checked: what a resumed
run continues and what a replay runs again.

The recorded campaign (`/campaign`, the resolved TOML with its rig inline) is validated again
and planned again; the plan must be the recorded one (`/plan`), posture for posture and setpoint
for setpoint, else the run is refused (the sequencer or the campaign changed since). An adaptive
campaign's second stage is planned again from the recorded first-stage postures.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from calib import IdentificationError, InputError
from daq.campaign import Campaign, loads_campaign
from daq.campaign_run import plan_rows, recorded_plan, recorded_text
from daq.overrides import Override
from daq.runfile import RunData, read_run
from sequencer import PlanError
from sequencer.plan import Plan, make_plan


@dataclasses.dataclass(frozen=True)
class RecordedCampaign:
    """A run file's campaign, its plan (the first stage of an adaptive one) and, when the run
    got that far, the second stage (`rest`)."""

    run: RunData
    campaign: Campaign
    plan: Plan
    rest: Plan | None


def plan_of(campaign: Campaign) -> Plan:
    """The campaign's plan; a PlanError becomes the InputError that names its file and key."""
    try:
        return make_plan(campaign.plan_spec(), campaign.nominal)
    except PlanError as exc:
        raise campaign.plan_error(exc) from None


def recorded_campaign(
    path: Path, what: str, overrides: Sequence[Override] = ()
) -> RecordedCampaign:
    """The campaign and plan of a run file of `daq run`; InputError names what is refused.
    `what`: the command's purpose, named when the file is not a run of `daq run` ("resume").
    `overrides` change the recorded campaign (a replay's `--set`); its plan must stay the one
    recorded."""
    run = read_run(path)
    if run.attrs.get("source") != "daq run":
        raise InputError(str(path), "source", f"is not a run of daq run; nothing to {what}")
    text = recorded_text(path, "campaign")
    source = run.attrs.get("campaign_path", str(path))
    try:
        campaign = loads_campaign(text, source, overrides)
    except InputError as exc:
        if exc.source != str(source):
            raise  # a file the recorded campaign names (its rig, geometry, postures)
        where = "/campaign" + (f" {exc.key}" if exc.key else "")
        raise InputError(str(path), where, exc.message) from None
    plan = plan_of(campaign)
    poses, moves, sliders = recorded_plan(path)
    k = len(plan)
    rows, setpoints = plan_rows(plan)
    first = moves < k if plan.stage == "first" else np.ones(len(moves), dtype=bool)
    same = (
        poses.shape[0] >= k
        and np.array_equal(poses[:k], np.array([r["pose"] for r in rows]))
        and np.array_equal(moves[first], np.array([s["move"] for s in setpoints]))
        and np.array_equal(sliders[first], np.array([s["sliders"] for s in setpoints]))
        and (plan.stage == "first" or poses.shape[0] == k)
    )
    if not same:
        given = " with " + " ".join(f"--set {ov.text}" for ov in overrides) if overrides else ""
        raise InputError(
            str(path), "/plan", f"the campaign it records{given} no longer gives the same plan"
        )
    rest = None
    if plan.stage == "first" and poses.shape[0] > k:
        # the second stage was planned: plan it again from the same first-stage postures
        from daq.adapt import second_stage

        try:
            rest = second_stage(
                campaign, plan, run.measurements.subset(np.arange(k)), run.valid[:k]
            )
        except (IdentificationError, PlanError) as exc:
            raise InputError(str(path), "/plan", f"the second stage: {exc}") from None
        rows2, setpoints2 = plan_rows(rest, offset=k)
        if not (
            np.array_equal(poses[k:], np.array([r["pose"] for r in rows2]))
            and np.array_equal(moves[~first], np.array([s["move"] for s in setpoints2]))
            and np.array_equal(sliders[~first], np.array([s["sliders"] for s in setpoints2]))
        ):
            raise InputError(
                str(path), "/plan", "the recorded second stage is not planned again the same"
            )
    return RecordedCampaign(run, campaign, plan, rest)
