"""`daq report RUN.h5 --out DIR`: a page of figures and tables about one run, `DIR/index.html`.

The identification is made by the report (see `daq.report.content`) with the options of
`daq.report.options`: the campaign's `[identify]` and seed for a run of `daq run`, otherwise
`daq identify`'s defaults; `--holdout`, `--seed`, `--method`, `--fix` and `--loss` replace them,
with the meaning they have for `daq identify`. `--out DIR`: a new directory, or with `--force`
an existing one whose report files are replaced (`daq.report.output`). Bad input, a refused
output and a damaged run file are one line and exit status 2, nothing written; a run from which
no identification can be made is not bad input: the page says why and shows the rest.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

from calib.identification import LOSSES, METHODS
from daq.commands import args as types

log = logging.getLogger("daq")


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser(
        "report", parents=[common], help="write a report of a run file (HTML and PNG figures)"
    )
    s.add_argument("run", type=types.path, metavar="RUN.h5")
    s.add_argument(
        "--out", type=types.path, required=True, metavar="DIR", help="directory of the report"
    )
    s.add_argument(
        "--holdout",
        type=types.fraction,
        metavar="F",
        help="fraction held out (default: the campaign's, else 0)",
    )
    s.add_argument(
        "--seed",
        type=types.seed,
        metavar="S",
        help="seed of the hold-out split (default: the campaign's, else 0)",
    )
    s.add_argument("--method", choices=METHODS, help="default: the campaign's, else fk")
    s.add_argument(
        "--fix", metavar="NAME,...", help="parameters held at nominal (wildcards: chain*.l)"
    )
    s.add_argument(
        "--loss", choices=LOSSES, help="robust loss (default: the campaign's, else linear)"
    )
    s.add_argument("--no-identify", action="store_true", help="show the run without identifying it")
    s.add_argument(
        "--force", action="store_true", help="write into DIR if it exists (its report files)"
    )
    s.set_defaults(func=run)


def _fixed(text: str | None) -> tuple[str, ...] | None:
    """The `--fix` patterns, checked as `daq identify` checks them (None: not given)."""
    from calib import InputError
    from calib.parameters import match_names

    if text is None:
        return None
    fixed = tuple(p.strip() for p in text.split(",") if p.strip())
    if match_names(fixed).all():
        raise InputError("--fix", text, "fixes every parameter: nothing is left to identify")
    return fixed


def run(args: argparse.Namespace) -> int:
    from daq import __version__
    from daq.console import shown
    from daq.report.build import FILE_NAMES, build
    from daq.report.content import assemble, read_content
    from daq.report.options import recorded_settings, with_overrides
    from daq.report.output import check_report_dir, write_report_dir

    run_path = Path(args.run)
    out = check_report_dir(args.out, FILE_NAMES, [run_path], force=args.force)
    fixed = _fixed(args.fix)
    data, extras = read_content(run_path)
    settings = with_overrides(
        recorded_settings(extras.campaign_text, str(run_path)),
        holdout=args.holdout,
        seed=args.seed,
        method=args.method,
        fixed=fixed,
        loss=args.loss,
    )
    log.info("reporting on %s", shown(run_path))
    content = assemble(args.run, data, extras, settings, identify=not args.no_identify)
    files = build(content, f"hexdaq {__version__}")
    write_report_dir(out, files)
    if not args.quiet:
        said = "" if content.identification else f"; no calibration: {content.why_not}"
        print(f"{shown(args.out)}: report of {shown(args.run)}, {len(files) - 1} figures{said}")
    return 0
