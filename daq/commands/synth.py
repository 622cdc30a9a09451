"""`daq synth OUT.h5 --model GEOMETRY.toml`: a synthetic campaign of the simulated rig (no I/O)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

from daq.commands import args as types

log = logging.getLogger("daq")


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser(
        "synth", parents=[common], help="write a synthetic campaign of the simulated rig (no I/O)"
    )
    s.add_argument("out", type=types.path, metavar="OUT.h5")
    s.add_argument(
        "--model", type=types.path, required=True, metavar="GEOMETRY.toml", help="nominal geometry"
    )
    s.add_argument(
        "--postures",
        type=types.postures,
        default=100,
        metavar="N",
        help=f"posture count, 1 to {types.MAX_POSTURES} (default 100)",
    )
    s.add_argument("--seed", type=types.seed, default=1, metavar="S")
    s.add_argument(
        "--errors",
        choices=("table1", "none", "paper"),
        default="table1",
        help="true-rig errors: Table-I-like (default), none, or paper (Table-I-like errors and "
        "every device-side effect of the simulator)",
    )
    s.add_argument("--force", action="store_true", help="replace OUT if it exists")
    s.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from calib import Geometry
    from daq.console import shown
    from daq.safe_write import Output, check_outputs
    from daq.simulated import synthesize_run

    check_outputs([Output(args.out, "OUT")], inputs=[Path(args.model)], force=args.force)
    nominal = Geometry.load(args.model)
    log.info("synthesizing %d postures into %s", args.postures, shown(args.out))
    info = synthesize_run(args.out, nominal, args.postures, args.seed, errors=args.errors)
    print(
        f"{shown(args.out)}: {info['n_postures']} postures, {info['n_valid']} valid, "
        f"seed {args.seed}"
    )
    return 0
