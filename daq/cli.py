"""The `daq` command line.

Exit status: 0 done, 2 bad input (one line on stderr naming the file and key), 3 a fault stopped
the run (data kept), 130 interrupted. BLAS runs single-threaded unless OPENBLAS_NUM_THREADS (or
OMP_NUM_THREADS) says otherwise: the problems here are small and threads cost more than they give.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import contextlib
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from calib.errors import IdentificationError, InputError

EXIT_OK, EXIT_BAD_INPUT, EXIT_FAULT, EXIT_INTERRUPTED = 0, 2, 3, 130
log = logging.getLogger("daq")


def _writable_target(path: Path, what: str) -> None:
    if path.exists() and path.is_dir():
        raise InputError(str(path), what, "is a directory")
    if not path.parent.exists():
        raise InputError(str(path), what, f"directory {path.parent} does not exist")


def _write_text_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def cmd_synth(args: argparse.Namespace) -> int:
    from calib import Geometry
    from daq.simulated import synthesize_run

    nominal = Geometry.load(args.model)
    if args.postures < 1:
        raise InputError("--postures", "", f"must be at least 1, got {args.postures}")
    out = Path(args.out)
    _writable_target(out, "OUT")
    info = synthesize_run(out, nominal, args.postures, args.seed, errors=args.errors)
    log.info(
        "wrote %s: %d postures, %d valid (seed %d)",
        out,
        info["n_postures"],
        info["n_valid"],
        args.seed,
    )
    print(f"{out}: {info['n_postures']} postures, {info['n_valid']} valid, seed {args.seed}")
    return EXIT_OK


def cmd_identify(args: argparse.Namespace) -> int:
    from rich.console import Console

    from calib import Geometry, IdentifyOptions
    from daq.identification_report import run_identification
    from daq.runfile import read_run, save_calibration
    from daq.tables import print_report

    run = read_run(args.run)
    nominal = Geometry.load(args.model) if args.model else None
    fixed = tuple(p for p in (args.fix or "").split(",") if p.strip())
    if not 0.0 <= args.holdout < 1.0:
        raise InputError("--holdout", "", f"must lie in [0, 1), got {args.holdout}")
    for target, what in ((args.out_model, "--out-model"), (args.json, "--json")):
        if target:
            _writable_target(Path(target), what)
    options = IdentifyOptions(method=args.method, fixed=fixed, loss=args.loss)
    from calib.parameters import match_names

    match_names(fixed)  # unknown patterns are bad input, before any work
    try:
        report = run_identification(
            run, nominal, holdout=args.holdout, seed=args.seed, options=options
        )
    except IdentificationError as exc:
        raise InputError(str(args.run), "/postures", str(exc)) from None
    summary = report.summary()
    console = Console(highlight=False, width=max(Console().width, 132))
    # files first: a reader that closes the pipe early must not cost the user the results
    if args.out_model:
        report.result.identified.save(args.out_model)
    if args.json:
        _write_text_atomic(Path(args.json), json.dumps(summary, indent=1))
    saved = save_calibration(args.run, summary, report.result.identified) if args.save else None
    if not args.quiet:
        print_report(report, console, parameters=not args.no_parameters)
    if args.out_model:
        console.print(f"identified geometry written to {args.out_model}")
    if args.json:
        console.print(f"summary written to {args.json}")
    if saved:
        console.print(f"results saved in {args.run}:/calibration/{saved}")
    return EXIT_OK


def cmd_inspect(args: argparse.Namespace) -> int:
    import h5py
    import numpy as np

    from daq.runfile import read_run

    run = read_run(args.run)
    print(
        f"{run.path}: {run.attrs.get('format')} v{run.attrs.get('format_version')}, "
        f"created {run.attrs.get('created', '?')}"
    )
    for k, v in sorted(run.attrs.items()):
        if k not in ("format", "format_version", "created"):
            print(f"  {k} = {v}")
    n = len(run.measurements)
    print(
        f"  postures: {n}, valid {int(np.sum(run.valid))}, "
        f"finite {int(np.sum(run.measurements.finite()))}"
    )
    print(
        f"  nominal: {run.nominal.name}, L0 = {run.nominal.L0:.4f} m; "
        f"truth stored: {run.truth is not None}"
    )
    with h5py.File(run.path, "r") as f:

        def show(name: str, obj: object) -> None:
            if isinstance(obj, h5py.Dataset):
                units = obj.attrs.get("units", "")
                print(f"  /{name}  {obj.shape} {obj.dtype}" + (f"  [{units}]" if units else ""))

        f.visititems(show)
    for name in run.calibrations:
        print(f"  calibration {name}")
    return EXIT_OK


def cmd_probe(args: argparse.Namespace) -> int:
    import asyncio
    import math

    from rich.console import Console
    from rich.table import Table

    from daq.probe import probe
    from daq.rig_runtime import read_endpoints
    from daq.rigfile import load_rig

    rig = load_rig(args.rig)
    endpoints = read_endpoints(args.endpoints) if args.endpoints else None
    rows = asyncio.run(probe(rig, seconds=args.seconds, endpoints=endpoints))
    healthy = all(r["valid"] and r["status"] == "ok" for r in rows)
    if args.json:
        print(
            json.dumps(
                {
                    "rig": str(rig.path),
                    "backend": rig.spec.backend,
                    "healthy": healthy,
                    "channels": rows,
                },
                indent=1,
            )
        )
    else:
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
        Console(highlight=False, width=max(Console().width, 100)).print(t)
    return EXIT_OK if healthy else EXIT_FAULT


def cmd_sim_serve(args: argparse.Namespace) -> int:
    import asyncio
    import signal

    from daq.rigfile import load_rig
    from daq.simulated import serve

    rig = load_rig(args.rig)
    out = Path(args.endpoints)
    _writable_target(out, "--endpoints")

    async def main() -> None:
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        assert task is not None
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, task.cancel)
        await serve(rig, out)

    with contextlib.suppress(asyncio.CancelledError):
        asyncio.run(main())
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "-v",
        "--verbose",
        action="count",
        default=argparse.SUPPRESS,
        help="more log output (-vv for debug)",
    )
    common.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        default=argparse.SUPPRESS,
        help="print only results and errors",
    )
    p = argparse.ArgumentParser(
        prog="daq",
        description="hexdaq: acquisition and calibration of parallel robots",
        parents=[common],
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser(
        "synth", parents=[common], help="write a synthetic campaign of the simulated rig (no I/O)"
    )
    s.add_argument("out", metavar="OUT.h5")
    s.add_argument("--model", required=True, metavar="GEOMETRY.toml", help="nominal geometry")
    s.add_argument("--postures", type=int, default=100, metavar="N")
    s.add_argument("--seed", type=int, default=1, metavar="S")
    s.add_argument(
        "--errors",
        choices=("table1", "none"),
        default="table1",
        help="true-rig errors: Table-I-like (default) or none",
    )
    s.set_defaults(func=cmd_synth)

    s = sub.add_parser(
        "identify", parents=[common], help="identify the geometric parameters from a run file"
    )
    s.add_argument("run", metavar="RUN.h5")
    s.add_argument(
        "--model",
        metavar="NOMINAL.toml",
        help="nominal geometry (default: the run's /model/nominal)",
    )
    s.add_argument("--out-model", metavar="OUT.toml", help="write the identified geometry")
    s.add_argument("--json", metavar="OUT.json", help="write the summary as JSON (SI units)")
    s.add_argument(
        "--holdout", type=float, default=0.0, metavar="F", help="fraction of postures held out"
    )
    s.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the hold-out split")
    s.add_argument("--method", choices=("fk", "ik-residual"), default="fk")
    s.add_argument(
        "--fix", metavar="NAME,...", help="parameters held at nominal (wildcards: chain*.l)"
    )
    s.add_argument(
        "--loss",
        choices=("linear", "soft_l1", "huber", "cauchy", "arctan"),
        default="linear",
        help="robust loss (default linear)",
    )
    s.add_argument(
        "--save", action="store_true", help="store the results in the run file under /calibration/"
    )
    s.add_argument("--no-parameters", action="store_true", help="leave the parameter table out")
    s.set_defaults(func=cmd_identify)

    s = sub.add_parser(
        "probe", parents=[common], help="connect to a rig, show one reading per channel"
    )
    s.add_argument("rig", metavar="RIG.toml", help="a rig file, or a campaign file that holds one")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    s.add_argument(
        "--seconds", type=float, default=1.0, help="clock seconds to count samples over (default 1)"
    )
    s.add_argument("--endpoints", metavar="FILE.json", help="connect to a running `daq sim serve`")
    s.set_defaults(func=cmd_probe)

    s = sub.add_parser("sim", parents=[common], help="the simulated rig")
    simsub = s.add_subparsers(dest="sim_command", required=True, metavar="SIMCOMMAND")
    s = simsub.add_parser(
        "serve", parents=[common], help="run the simulated rig behind a socketcand hub and a pty"
    )
    s.add_argument("rig", metavar="RIG.toml")
    s.add_argument(
        "--endpoints", required=True, metavar="FILE.json", help="where to publish the endpoints"
    )
    s.set_defaults(func=cmd_sim_serve)

    s = sub.add_parser("inspect", parents=[common], help="summarise a run file")
    s.add_argument("run", metavar="RUN.h5")
    s.set_defaults(func=cmd_inspect)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.verbose = getattr(args, "verbose", 0)
    args.quiet = getattr(args, "quiet", False)
    level = logging.DEBUG if args.verbose > 1 else logging.INFO if args.verbose else logging.WARNING
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args))
    except InputError as exc:
        print(f"daq: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("daq: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # output piped into a reader that stopped reading (head, less)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
