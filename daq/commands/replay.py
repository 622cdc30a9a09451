"""`daq replay RUN.h5 --out REPLAY.h5 [--speed F|max]`: a logged run again through the same drivers
and runtime, without the rig (`daq.replay`), then identified as `daq run` identifies, and
compared with the original: the postures that differ, the commands that differ, the identified
parameters. Exit status 0 whatever the differences (they are the result, printed and recorded
in `REPLAY.h5:/replay`); 2 for a file that cannot be replayed; 130 interrupted (the replay file
kept up to its last posture).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
from pathlib import Path
from typing import Any

from daq.commands import args as types
from daq.commands.args import add_overrides

log = logging.getLogger("daq")


def speed(text: str) -> float | str:
    """`max` or a finite speed factor > 0."""
    if text == "max":
        return "max"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or max, got {text!r}") from None
    if not (math.isfinite(value) and 0.0 < value <= 1000.0):
        raise argparse.ArgumentTypeError(f"must lie in (0, 1000] or be max, got {text}")
    return value


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser(
        "replay",
        parents=[common],
        help="run a logged campaign again through the drivers and runtime, without the rig",
    )
    s.add_argument("run", type=types.path, metavar="RUN.h5")
    s.add_argument("--out", type=types.path, required=True, metavar="REPLAY.h5")
    s.add_argument(
        "--speed",
        type=speed,
        default="max",
        metavar="F|max",
        help="clock speed: max (stepped, as fast as possible; default) or a factor (1: as logged)",
    )
    add_overrides(s)
    s.add_argument("--no-identify", action="store_true", help="skip the identification")
    s.add_argument("--force", action="store_true", help="replace REPLAY.h5 if it exists")
    s.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from calib import InputError
    from daq.boundary import SignalStop
    from daq.commands.run import identify_run
    from daq.overrides import parse_override
    from daq.recorded_run import recorded_campaign
    from daq.replay import (
        compare_calibrations,
        compare_commands,
        compare_postures,
        lateness,
        read_recording,
        replay,
        save_summary,
    )
    from daq.safe_write import Output, check_outputs
    from drivers.stepped import SteppedLoop

    original, out = Path(args.run), Path(args.out)
    check_outputs([Output(out, "--out")], inputs=[original], force=args.force)
    overrides = [parse_override(text) for text in args.overrides]
    recorded = recorded_campaign(original, "replay", overrides)
    campaign = recorded.campaign
    kinds = {n: t.kind for n, t in campaign.rig.spec.transports.items()}
    recording = read_recording(original, kinds)  # refused here (exit 2) before any write
    stops = SignalStop()

    async def main() -> Any:
        stops.install()
        return await replay(recorded, original, out, args.speed, recording)

    factory = SteppedLoop if args.speed == "max" else None
    try:
        with asyncio.Runner(loop_factory=factory) as runner:
            result = runner.run(main())
    except asyncio.CancelledError:
        raise stops.interruption() from None
    identified = None
    if campaign.spec.identify.enabled and not args.no_identify:
        try:
            identify_run(out, campaign, quiet=args.quiet)
        except InputError as exc:  # too few valid postures replayed: said, not fatal
            log.warning("no identification of the replay: %s", exc.message)
        identified = compare_calibrations(original, out)
    summary = {
        "original": str(original),
        "speed": args.speed,
        "cut_short": result.cut_short,
        "wall_s": result.wall_s,
        "clock_s": result.outcome.clock_s if result.outcome is not None else None,
        "original_clock_s": _original_clock(recording),
        "postures": compare_postures(original, out),
        "commands": compare_commands(recording.sent, result.players),
        "lateness_s": lateness(result.players),
        "calibration": identified,
        # rows of the original left out at the end of a table for a torn tail
        "left_out": recording.left_out,
    }
    save_summary(out, summary)
    _print(summary, out)
    return 0


def _original_clock(recording: Any) -> float:
    """The clock time the original run's recording spans (its last record's time)."""
    ends = [float(r.t_clock[-1]) for r in recording.received.values() if len(r)]
    return max(ends) if ends else 0.0


def _print(summary: dict[str, Any], out: Path) -> None:
    from daq.runfile import torn_text

    p = summary["postures"]
    lines = [
        f"{out}: replay of {summary['original']} at speed {summary['speed']}"
        + (" (the recording ended first: cut short)" if summary["cut_short"] else ""),
        f"postures: {p['identical']} of {p['compared']} identical "
        f"(original {p['original']}, replay {p['replayed']})",
    ]
    for d in p["differ"][:20]:
        lines.append(f"  posture {d['posture']} differs in {', '.join(d['datasets'])}")
    if len(p["differ"]) > 20:
        lines.append(f"  ... and {len(p['differ']) - 20} more")
    for name, c in summary["commands"].items():
        k = c["first_difference"]
        if k is None:
            how = "the same frames in the same order"
        elif c["prefix"]:
            longer = "replay" if c["replayed"] > k else "original"
            how = f"the first {k} the same, then only the {longer} sent more"
        else:
            how = f"the first difference at frame {k}"
        lines.append(
            f"commands on {name}: {c['replayed']} sent, {c['logged']} logged: {how}"
            + f" (sent at times up to {c['max_time_difference_s'] * 1e3:.3f} ms apart)"
        )
    late = summary["lateness_s"]
    lines.append(
        f"records delivered late by p50 {late['p50'] * 1e3:.3f} ms, p99 {late['p99'] * 1e3:.3f}"
        f" ms, max {late['max'] * 1e3:.3f} ms (clock time)"
    )
    for table, rows in summary.get("left_out", {}).items():
        lines.append(f"original: {torn_text(table, rows)}: left out")
    cal = summary["calibration"]
    if cal is not None:
        lines.append(
            "identified parameters: "
            + ("identical" if cal["identical"] else "differ")
            + f" (largest difference {cal['max_abs_difference']:.3g})"
        )
    ratio = (summary["original_clock_s"] or 0.0) / summary["wall_s"] if summary["wall_s"] else 0.0
    lines.append(
        f"{summary['wall_s']:.1f} s of wall time for {summary['original_clock_s']:.1f} s of "
        f"recorded clock time ({ratio:.1f}x)"
    )
    print("\n".join(lines))
    log.debug("replay summary: %s", json.dumps(summary))
