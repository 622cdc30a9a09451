"""`daq probe RIG.toml`: connect to a rig and show one reading per channel with its health."""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

from daq.commands import args as types


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser(
        "probe", parents=[common], help="connect to a rig, show one reading per channel"
    )
    s.add_argument("rig", metavar="RIG.toml", help="a rig file, or a campaign file that holds one")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    s.add_argument(
        "--seconds",
        type=types.seconds,
        default=1.0,
        help="clock seconds to count samples over, at most 3600 (default 1)",
    )
    s.add_argument("--endpoints", metavar="FILE.json", help="connect to a running `daq sim serve`")
    s.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import asyncio

    from rich.table import Table

    from daq.console import make_console
    from daq.probe import probe
    from daq.rig_runtime import read_endpoints
    from daq.rigfile import load_rig

    rig = load_rig(args.rig)
    endpoints = read_endpoints(args.endpoints) if args.endpoints else None
    rows = asyncio.run(probe(rig, seconds=args.seconds, endpoints=endpoints))
    healthy = all(r["valid"] and r["status"] == "ok" for r in rows)
    if args.json:
        doc = {"rig": str(rig.path), "backend": rig.spec.backend, "healthy": healthy}
        print(json.dumps({**doc, "channels": rows}, indent=1))
        return 0 if healthy else 3
    t = Table(title=f"{rig.path} ({rig.spec.backend})", title_justify="left")
    for head in ("device", "driver", "channel", "value", "raw", "rate Hz", "status"):
        t.add_column(head, justify="right" if head in ("value", "raw", "rate Hz") else "left")
    for r in rows:
        v = r["value"]
        if v is None:
            shown = "-"
        elif r["unit"] == "rad":
            shown = f"{math.degrees(v):.5f} deg"
        else:
            shown = f"{v * 1e3:.4f} mm"
        t.add_row(
            r["device"],
            r["driver"],
            r["channel"],
            shown,
            str(r["raw"]),
            f"{r['rate_hz']:.1f}",
            r["status"],
        )
    make_console(100).print(t)
    return 0 if healthy else 3
