"""`daq identify RUN.h5`: the geometric parameters from a run file, Table I before and after.

Outputs: `--out-model` and `--json` may replace a previous output of their own kind (an existing
geometry file, an existing `daq identify --json` summary), recognised by content, because
re-identifying into the same files is the ordinary loop of a calibration; anything else that
exists is replaced only with `--force`. `--save` extends the run file all or nothing.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from daq.commands import args as types

log = logging.getLogger("daq")


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser(
        "identify", parents=[common], help="identify the geometric parameters from a run file"
    )
    s.add_argument("run", type=types.path, metavar="RUN.h5")
    s.add_argument(
        "--model",
        type=types.path,
        metavar="NOMINAL.toml",
        help="nominal geometry (default: the run's /model/nominal)",
    )
    s.add_argument(
        "--out-model", type=types.path, metavar="OUT.toml", help="write the identified geometry"
    )
    s.add_argument(
        "--json", type=types.path, metavar="OUT.json", help="write the summary as JSON (SI units)"
    )
    s.add_argument(
        "--holdout", type=types.fraction, default=0.0, metavar="F", help="fraction held out"
    )
    s.add_argument(
        "--seed", type=types.seed, default=0, metavar="S", help="seed of the hold-out split"
    )
    s.add_argument("--method", choices=("fk", "ik-residual"), default="fk")
    s.add_argument(
        "--fix", metavar="NAME,...", help="parameters held at nominal (wildcards: chain*.l)"
    )
    s.add_argument(
        "--model-extension",
        metavar="NAME,...",
        help="identify device parameters beyond the paper's model as well: ujoint, encoder, "
        "inclinometer or all (fk method only; their parameters can be held with --fix)",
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
    s.add_argument("--force", action="store_true", help="replace existing outputs of any kind")
    s.set_defaults(func=run)


def is_geometry_file(path: Path) -> bool:
    """True if `path` holds a valid geometry TOML (a previous `--out-model`)."""
    from calib import Geometry, InputError

    try:
        Geometry.load(path)
    except InputError:
        return False
    return True


def is_identify_summary(path: Path) -> bool:
    """True if `path` holds a previous `daq identify --json` summary."""
    from calib import InputError
    from calib.files import read_text

    try:
        doc = json.loads(read_text(path))
    except (InputError, ValueError):
        return False
    return isinstance(doc, dict) and {"n_postures", "rms_after", "parameters"} <= doc.keys()


def run(args: argparse.Namespace) -> int:
    from calib import Geometry, IdentificationError, IdentifyOptions, InputError
    from calib.extension import extension_names, parse_extensions
    from calib.parameters import PARAMETER_NAMES, match_names
    from daq.console import make_console, shown
    from daq.identification_report import run_identification
    from daq.runfile import read_run, save_calibration
    from daq.safe_write import Output, check_in_place, check_outputs, write_text
    from daq.tables import print_report

    run_path = Path(args.run)
    inputs = [run_path] + ([Path(args.model)] if args.model else [])
    check_outputs(
        [
            Output(args.out_model, "--out-model", is_geometry_file) if args.out_model else None,
            Output(args.json, "--json", is_identify_summary) if args.json else None,
        ],
        inputs=inputs,
        force=args.force,
    )
    fixed = tuple(p.strip() for p in (args.fix or "").split(",") if p.strip())
    extension = parse_extensions(args.model_extension or "")
    if args.model_extension is not None and not extension:
        raise InputError("--model-extension", args.model_extension, "names no extension")
    if extension and args.method != "fk":
        raise InputError("--model-extension", args.model_extension, "needs --method fk")
    # unknown patterns are bad input, before any work
    match_names(fixed, PARAMETER_NAMES + extension_names(extension))
    data = read_run(run_path)
    if args.save:
        check_in_place(run_path, "--save")
    if args.save and data.open_for_writing:
        raise InputError(
            str(run_path),
            "--save",
            "the file is still open for writing (or its writer stopped without closing it); "
            "it can be read but not extended",
        )
    nominal = Geometry.load(args.model) if args.model else None
    options = IdentifyOptions(method=args.method, fixed=fixed, loss=args.loss, extension=extension)
    log.info("identifying from %s (%d postures)", shown(run_path), len(data.measurements))
    try:
        report = run_identification(
            data, nominal, holdout=args.holdout, seed=args.seed, options=options
        )
    except IdentificationError as exc:
        raise InputError(str(run_path), "/postures", str(exc)) from None
    summary = report.summary()
    # the run file first (the write most likely to be refused late), then the other files, then
    # the tables: a reader that closes the pipe early must not cost the user the results
    saved = save_calibration(run_path, summary, report.result.identified) if args.save else None
    if args.out_model:
        write_text(args.out_model, report.result.identified.dumps())
    if args.json:
        write_text(args.json, json.dumps(summary, indent=1))
    console = make_console(132)
    if not args.quiet:
        print_report(report, console, parameters=not args.no_parameters)
        if report.result.extension is not None:
            print_extension(report.result.extension, console)
    if args.out_model:
        console.print(f"identified geometry written to {shown(args.out_model)}")
    if args.json:
        console.print(f"summary written to {shown(args.json)}")
    if saved:
        console.print(f"results saved in {shown(args.run)}:/calibration/{saved}")
    return 0


def print_extension(x: Any, console: Any) -> None:
    """The extension parameters (mm, deg, or parts per million for the dimensionless ones) with
    their std, and which are weak."""
    import math

    from rich.table import Table

    from calib.extension import units_of

    scale = {"m": (1e3, "mm"), "rad": (180.0 / math.pi, "deg"), "1": (1e6, "ppm")}
    t = Table(title=f"Model extension ({', '.join(x.groups)})", title_justify="left")
    for head in ("parameter", "unit", "nominal", "identified", "std", ""):
        t.add_column(head, justify="left" if head in ("parameter", "unit", "") else "right")
    for i, name in enumerate(x.names):
        if not x.active[i]:
            continue
        k, unit = scale[units_of(name)]
        if not x.free[i]:
            std, note = "fixed", ""
        elif not x.identifiable[i]:
            std, note = "unidentifiable", "weak"
        else:
            std, note = f"{x.std[i] * k:.4f}", "weak" if name in x.weak else ""
        t.add_row(name, unit, f"{x.nominal[i] * k:.4f}", f"{x.value[i] * k:.4f}", std, note)
    console.print(t)
    if x.weak:
        console.print(
            f"  weak extension parameters (hold them with --fix): {', '.join(x.weak)}",
            highlight=False,
        )
    pairs = x.correlated()
    if pairs:
        shown = ", ".join(f"{a}~{b} ({c:+.3f})" for a, b, c in pairs[:5])
        more = f" and {len(pairs) - 5} more" if len(pairs) > 5 else ""
        console.print(f"  |correlation| > 0.95: {shown}{more}", highlight=False)
