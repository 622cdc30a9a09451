"""`daq probe RIG.toml`: connect to a rig and show one reading per channel with its health."""

from __future__ import annotations

import argparse
import json
import logging
import math
from typing import Any

from daq.commands import args as types

log = logging.getLogger("daq")


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser(
        "probe", parents=[common], help="connect to a rig, show one reading per channel"
    )
    s.add_argument(
        "rig",
        type=types.path,
        metavar="RIG.toml",
        help="a rig file, or a campaign file that holds one",
    )
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    s.add_argument(
        "--seconds",
        type=types.seconds,
        default=1.0,
        help="clock seconds to count samples over, at most 3600 (default 1)",
    )
    s.add_argument(
        "--endpoints",
        type=types.path,
        metavar="FILE.json",
        help="connect to a running `daq sim serve` (its clock speed is the probe's)",
    )
    s.set_defaults(func=run)


MAX_ENDPOINTS_BYTES = 65536


def read_endpoints(path: str) -> dict[str, Any]:
    """The endpoints file of a running `daq sim serve`, read defensively and checked before any
    connection: `can` (python-can settings), `serial` (the path of the meter's pty), `speed`
    (the served simulator's clock speed factor, which the probe's clock then runs at)."""
    import os
    import stat

    from calib import InputError
    from calib.files import file_kind, load_json
    from daq.rig_runtime import check_speed

    doc = load_json(path, limit=MAX_ENDPOINTS_BYTES)
    if not isinstance(doc, dict):
        raise InputError(path, "", "must be a JSON object with can and serial (daq sim serve)")
    for key in ("can", "serial"):
        if key not in doc:
            raise InputError(path, key, "missing endpoint")
    can = doc["can"]
    if not isinstance(can, dict):
        raise InputError(path, "can", "must be an object (interface, channel, host, port)")
    if not isinstance(can.get("interface"), str) or not can["interface"]:
        raise InputError(path, "can.interface", "must name a python-can interface")
    for key in ("channel", "host"):
        if key in can and not isinstance(can[key], str):
            raise InputError(path, f"can.{key}", f"must be a string, got {can[key]!r}")
    port = can.get("port")
    if "port" in can and not (
        isinstance(port, int) and not isinstance(port, bool) and 0 < port < 65536
    ):
        raise InputError(path, "can.port", f"must be a TCP port in [1, 65535], got {port!r}")
    serial = doc["serial"]
    if not isinstance(serial, str) or not serial:
        raise InputError(path, "serial", "must be the path of a terminal device")
    try:
        mode = os.stat(serial).st_mode
    except OSError as exc:
        raise InputError(
            path, "serial", f"{serial}: {exc.strerror} (is the server still running?)"
        ) from None
    if not stat.S_ISCHR(mode):
        raise InputError(path, "serial", f"{serial} is {file_kind(mode)}, expected a terminal")
    doc["speed"] = check_speed(doc, path)
    return doc


def run(args: argparse.Namespace) -> int:
    from rich.table import Table

    from daq.console import make_console, shown
    from daq.probe import probe
    from daq.rig_runtime import run_loop
    from daq.rigfile import load_rig

    rig = load_rig(args.rig)
    endpoints = read_endpoints(args.endpoints) if args.endpoints else None
    log.info("probing %s (%s) for %g s", shown(rig.path), rig.spec.backend, args.seconds)
    rows = run_loop(rig, probe(rig, seconds=args.seconds, endpoints=endpoints), endpoints)
    healthy = all(r["valid"] and r["status"] == "ok" for r in rows)
    if args.json:
        doc = {"rig": str(rig.path), "backend": rig.spec.backend, "healthy": healthy}
        print(json.dumps({**doc, "channels": rows}, indent=1))
        return 0 if healthy else 3
    t = Table(title=f"{shown(rig.path)} ({rig.spec.backend})", title_justify="left")
    for head in ("device", "driver", "channel", "value", "raw", "rate Hz", "status"):
        t.add_column(head, justify="right" if head in ("value", "raw", "rate Hz") else "left")
    for r in rows:
        v = r["value"]
        if v is None:
            value_text = "-"
        elif r["unit"] == "rad":
            value_text = f"{math.degrees(v):.5f} deg"
        else:
            value_text = f"{v * 1e3:.4f} mm"
        t.add_row(
            shown(r["device"]),
            r["driver"],
            r["channel"],
            value_text,
            str(r["raw"]),
            f"{r['rate_hz']:.1f}",
            r["status"],
        )
    make_console(100).print(t)
    return 0 if healthy else 3
