"""`daq check CAMPAIGN.toml [--set KEY=VALUE ...] [--plan-out PLAN.csv]`: validate a campaign and
make its plan, every posture, waypoint and setpoint checked, and print a summary to judge it by.

It touches no device, starts no simulator and writes nothing but `--plan-out` (the postures in
visiting order, readable as a posture file), through the safe writer: checked before any work,
refused if it exists unless `--force`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from daq.commands.args import add_overrides


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser(
        "check", parents=[common], help="validate a campaign and check its plan (no device)"
    )
    s.add_argument("campaign", metavar="CAMPAIGN.toml")
    add_overrides(s)
    s.add_argument("--plan-out", metavar="PLAN.csv", help="write the planned postures (CSV)")
    s.add_argument("--force", action="store_true", help="replace PLAN.csv if it exists")
    s.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from daq.campaign import load_campaign
    from daq.console import make_console
    from daq.overrides import parse_override
    from daq.plan_report import check_campaign, plan_table, print_summary
    from daq.safe_write import Output, check_outputs, write_text
    from sequencer import PlanError

    path = Path(args.campaign)
    overrides = [parse_override(text) for text in args.overrides]
    out = Path(args.plan_out) if args.plan_out else None
    outputs = [Output(out, "--plan-out")] if out else []
    check_outputs(outputs, inputs=[path], force=args.force)
    campaign = load_campaign(path, overrides)
    check_outputs(outputs, inputs=list(campaign.inputs), force=args.force)
    try:
        summary = check_campaign(campaign)
    except PlanError as exc:
        raise campaign.plan_error(exc) from None
    if out is not None:
        write_text(out, plan_table(summary))
    console = make_console(100)
    if not args.quiet:
        print_summary(summary, console)
    if out is not None:
        console.print(f"plan written to {out}")
    return 0
