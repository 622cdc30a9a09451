"""`daq run CAMPAIGN.toml [--out RUN.h5] [--no-identify] [--set KEY=VALUE ...]` and
`daq run --resume RUN.h5 [--no-identify]`: a whole calibration campaign.

The campaign is validated and planned before anything is connected (bad input: exit 2, nothing
created). The run file is never an existing file (`--force` replaces it; `--resume` continues
one). SIGINT or SIGTERM stops the motion, closes the file at a posture boundary and exits 130; a
fault whose policy aborts exits 3; in both cases the run can be resumed. After the last posture
the identifier runs on the valid postures with the campaign's `[identify]` options; its results
go under `/calibration/` all or nothing, and Table I is printed as by `daq identify`. With
`[telemetry.mqtt]` the run is published live on an MQTT broker (daq.telemetry): its state, each
posture, fault and the final Table I; remote pause, resume and abort act at posture boundaries.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import sys
from pathlib import Path
from typing import Any

from daq.commands.args import add_overrides

log = logging.getLogger("daq")


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("run", parents=[common], help="run a calibration campaign end to end")
    s.add_argument("campaign", nargs="?", metavar="CAMPAIGN.toml")
    s.add_argument("--out", metavar="RUN.h5", help="the run file (default: campaign.output)")
    s.add_argument("--resume", metavar="RUN.h5", help="continue a run that was stopped")
    s.add_argument("--no-identify", action="store_true", help="skip the identification at the end")
    add_overrides(s)
    s.add_argument("--force", action="store_true", help="replace RUN.h5 if it exists")
    s.set_defaults(func=run)


def _resumed(path: Path) -> tuple[Any, Any, Any]:
    """The campaign and plan of a run file to resume; refuses what cannot be resumed."""
    from calib import InputError
    from daq.recorded_run import recorded_campaign

    rec = recorded_campaign(path, "resume")
    campaign, plan = rec.campaign, rec.plan
    total = campaign.spec.postures.count if plan.stage == "first" else len(plan)
    if len(rec.run.measurements) >= total and rec.run.attrs.get("state") == "complete":
        raise InputError(
            str(path), "/postures", f"the run is finished ({total} of {total} postures)"
        )
    # every posture in, but stopped before its end (the way home, the identification): a resume
    # finishes those
    return campaign, plan, rec.rest


def run(args: argparse.Namespace) -> int:
    from calib import InputError
    from daq import telemetry
    from daq.boundary import SignalStop
    from daq.campaign import load_campaign
    from daq.campaign_run import execute
    from daq.overrides import parse_override
    from daq.rig_runtime import run_loop
    from daq.run_control import RunControl
    from daq.safe_write import Output, check_outputs

    if args.resume:
        if args.campaign or args.overrides or args.out:
            raise InputError(
                "daq run",
                "--resume",
                "continues a run as recorded: give no campaign, --set or --out",
            )
        out = Path(args.resume)
        campaign, plan, rest = _resumed(out)
    else:
        if not args.campaign:
            raise InputError("daq run", "", "give a campaign file, or --resume RUN.h5")
        path = Path(args.campaign)
        overrides = [parse_override(text) for text in args.overrides]
        campaign = load_campaign(path, overrides)
        out = Path(args.out) if args.out else Path(campaign.spec.campaign.output)
        check_outputs([Output(out, "--out")], inputs=list(campaign.inputs), force=args.force)
        from daq.recorded_run import plan_of

        plan = plan_of(campaign)
        rest = None

    total = campaign.spec.postures.count if plan.stage == "first" else len(plan)
    display = _Display(total, quiet=args.quiet)
    stops = SignalStop()
    # [telemetry.mqtt]: refused here (exit 2) before anything is connected or written
    tele = telemetry.for_campaign(campaign, out, total)

    async def main() -> Any:
        stops.install()
        # opt-in: HEXDAQ_LOOP_LAG=PATH.json measures the event loop's lag (daq/loop_lag.py)
        from daq import loop_lag

        lag = loop_lag.from_environment([*campaign.inputs, out])
        control = RunControl()
        if tele is not None:
            await tele.open(control)
        try:
            return await execute(
                campaign,
                plan,
                out,
                resume=bool(args.resume),
                rest=rest,
                on_progress=display,
                observers=[tele.observer] if tele is not None else [],
                control=control,
            )
        except BaseException as exc:
            if tele is not None:
                tele.ended(exc)
            raise
        finally:
            if tele is not None:
                await tele.suspend()
            if lag is not None:
                lag.finish()

    try:
        try:
            with display:
                outcome = run_loop(campaign.rig, main())
        except asyncio.CancelledError:
            raise stops.interruption() from None
        p = outcome.progress
        print(
            f"{out}: {p.done} of {outcome.planned} postures, {p.valid} valid, {p.retried} retried"
            + (f", faults {dict(p.faults)}" if p.faults else "")
            + f"; {outcome.clock_s:.1f} s of rig time in {outcome.wall_s:.1f} s"
        )
        report, calibration = None, ""
        if campaign.spec.identify.enabled and not args.no_identify:
            report, calibration = identify_run(out, campaign, quiet=args.quiet)
    except BaseException as exc:
        if tele is not None:
            tele.ended(exc)
            tele.finish()
        raise
    if tele is not None:
        summary = report.summary() if report is not None else None
        tele.finish(summary=summary, calibration=calibration)
    return 0


def identify_run(out: Path, campaign: Any, *, quiet: bool) -> tuple[Any, str]:
    """Identify on the run's valid postures; prints Table I; returns the report and the name
    of the calibration saved under /calibration/."""
    from calib import IdentificationError, IdentifyOptions, InputError
    from daq.console import make_console
    from daq.identification_report import run_identification
    from daq.runfile import read_run, save_calibration
    from daq.tables import print_report

    s = campaign.spec.identify
    data = read_run(out)
    options = IdentifyOptions(method=s.method, fixed=tuple(s.fix), loss=s.loss)
    try:
        report = run_identification(
            data, None, holdout=s.holdout, seed=campaign.spec.campaign.seed, options=options
        )
    except IdentificationError as exc:
        raise InputError(str(out), "/postures", f"identification: {exc}") from None
    name = save_calibration(out, report.summary(), report.result.identified)
    console = make_console(132)
    if not quiet:
        print_report(report, console, parameters=False)
    console.print(f"results saved in {out}:/calibration/{name}")
    return report, name


class _Display:
    """Progress: a rich bar on a terminal, one line per posture otherwise, nothing with -q."""

    def __init__(self, total: int, *, quiet: bool) -> None:
        self.total, self.quiet = total, quiet
        self.bar: Any = None
        self.task: Any = None

    def __enter__(self) -> _Display:
        if not self.quiet and sys.stderr.isatty():
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeRemainingColumn,
            )

            self.bar = Progress(
                TextColumn("posture"),
                MofNCompleteColumn(),
                BarColumn(),
                TimeRemainingColumn(),
                TextColumn("{task.fields[status]}"),
                transient=False,
            )
            self.bar.start()
            self.task = self.bar.add_task("run", total=self.total, status="")
        return self

    def __call__(self, p: Any) -> None:
        status = f"valid {p.valid}, retried {p.retried}" + (
            f", faults {dict(p.faults)}" if p.faults else ""
        )
        if self.bar is not None:
            self.bar.update(self.task, completed=p.done, status=status)
        elif not self.quiet:
            print(f"posture {p.done} of {self.total}: {status}", file=sys.stderr, flush=True)

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            with contextlib.suppress(Exception):
                self.bar.stop()
