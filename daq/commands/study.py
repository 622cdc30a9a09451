"""`daq study STUDY.toml [--scheduler ADDRESS] [--workers N] [--out DIR] [--force]`: a
Monte-Carlo study of synthetic campaigns and identifications over a grid, run on Dask.

The study file is validated and its rigs loaded, and `--out DIR` checked, before any cluster is
started: bad input is one line and exit status 2, nothing written. The cells run on a new
`LocalCluster` of `--workers` processes on 127.0.0.1 (default one a core), or on the running
cluster whose scheduler is at `--scheduler`. DIR (default: the study's `study.output`) gets
`study.csv`, `study.json` and the figures, written through the safe writer: a new directory
appears whole or not at all; an existing one is written into only with `--force` (its study
files replaced, every other file left alone), as `daq report` does.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
import time
from pathlib import Path
from typing import Any

from daq.commands import args as types

log = logging.getLogger("daq")

CSV_NAME = "study.csv"
JSON_NAME = "study.json"
MAX_WORKERS = 256


def workers(text: str) -> int:
    """A worker count in [1, MAX_WORKERS]."""
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 1 <= value <= MAX_WORKERS:
        raise argparse.ArgumentTypeError(f"must lie in [1, {MAX_WORKERS}], got {text}")
    return value


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser(
        "study",
        parents=[common],
        help="a Monte-Carlo study of synthetic campaigns and identifications, on Dask",
    )
    s.add_argument("study", type=types.path, metavar="STUDY.toml")
    s.add_argument(
        "--out", type=types.path, metavar="DIR", help="directory of the results (study.output)"
    )
    s.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a running Dask scheduler, tcp://HOST:PORT (default: a local cluster)",
    )
    s.add_argument(
        "--workers",
        type=workers,
        metavar="N",
        help="worker processes of the local cluster (default: one a core)",
    )
    s.add_argument(
        "--force", action="store_true", help="write into DIR if it exists (its study files)"
    )
    s.set_defaults(func=run)


def shared_settings(study: Any) -> Any:
    """What every cell of `study` shares (`daq.study.task.Shared`)."""
    from calib import IdentifyOptions
    from daq.study.task import Shared

    sp = study.spec
    p = sp.postures
    return Shared(
        seed=sp.study.seed,
        nominals=dict(zip(sp.grid.rigs, study.rigs, strict=True)),
        postures={
            "min_separation": p.min_separation,
            "candidates": p.candidates,
            "criterion": p.criterion,
            "lvdt_levels": p.grid.lvdt_levels,
            "phi_levels": p.grid.phi_levels,
        },
        limits=sp.workspace.limits(),
        options=IdentifyOptions(
            method=sp.identify.method,
            fixed=tuple(sp.identify.fix),
            loss=sp.identify.loss,
            max_nfev=sp.identify.max_evaluations,
        ),
        holdout_postures=sp.study.holdout_postures,
    )


def run(args: argparse.Namespace) -> int:
    from daq.console import make_console, shown
    from daq.report.output import check_report_dir, write_report_dir
    from daq.study import figures, results
    from daq.study.grid import cells
    from daq.study.run import client_for, default_workers, run_cells
    from daq.study.study_file import load_study

    if args.scheduler is not None and args.workers is not None:
        raise _usage_error("--workers", "sizes the local cluster; a --scheduler's has its own")
    study = load_study(args.study)
    out_name = args.out if args.out is not None else study.spec.study.output
    names = (*figures.FILE_NAMES, JSON_NAME, CSV_NAME)
    out = check_report_dir(out_name, names, study.inputs, force=args.force)
    grid = cells(study)
    shared = shared_settings(study)
    n_workers = args.workers or default_workers()
    where = args.scheduler or f"a local cluster of {n_workers} workers"
    log.info("study %s: %d campaigns on %s", shown(args.study), len(grid), shown(where))
    t0 = time.perf_counter()
    with client_for(args.scheduler, n_workers, verbose=args.verbose) as client:
        n_running = len(client.scheduler_info(n_workers=-1).get("workers", {}))
        t1 = time.perf_counter()
        with _Bar(len(grid), quiet=args.quiet) as bar:
            rows = run_cells(client, grid, shared, on_result=bar)
        t2 = time.perf_counter()
    summary = {
        "campaigns": len(grid),
        "workers": n_running,
        "scheduler": args.scheduler,
        "startup_s": t1 - t0,
        "wall_s": t2 - t1,
        "campaigns_per_s": len(grid) / (t2 - t1) if t2 > t1 else None,
    }
    settings = {
        **study.spec.model_dump(mode="json"),
        "file": str(study.path),
    }
    files = figures.figures(rows)
    files[JSON_NAME] = results.to_json(rows, settings, summary).encode()
    files[CSV_NAME] = results.to_csv(rows).encode()
    write_report_dir(out, files)
    console = make_console(120)
    if not args.quiet:
        _print_answer(console, results.by_design(rows))
    n_cal = sum(results.calibrated(r) for r in rows)
    n_ok = sum(r["status"] == "ok" for r in rows)
    print(
        f"{shown(out_name)}: {len(rows)} campaigns ({n_cal} calibrated, {n_ok} converged) "
        f"on {n_running} workers in {summary['wall_s']:.1f} s "
        f"({summary['campaigns_per_s'] or 0:.2f} campaigns/s)"
    )
    return 0


def _usage_error(option: str, message: str) -> Exception:
    from calib import InputError

    return InputError("daq study", option, message)


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.4g}"


def _print_answer(console: Any, table: list[dict[str, Any]]) -> None:
    from rich.table import Table

    t = Table(
        title="hold-out position RMS after calibration, mm (median, upper quartile)",
        title_justify="left",
    )
    cols = ("rig", "errors", "model", "noise", "strategy", "postures", "calibrated", "converged")
    for col in (*cols, "median", "q75"):
        t.add_column(col, justify="left" if col in cols[:3] + ("strategy",) else "right")
    for r in table:
        t.add_row(
            Path(r["rig"]).stem,
            r["errors"],
            r["model_extension"],
            f"{r['noise']:g}",
            r["strategy"],
            str(r["postures"]),
            f"{r['calibrated']}/{r['replicates']}",
            f"{r['converged']}/{r['replicates']}",
            _fmt(r["median_mm"]),
            _fmt(r["q75_mm"]),
        )
    console.print(t)


class _Bar:
    """Progress: a rich bar on stderr when it is a terminal, nothing otherwise or with -q."""

    def __init__(self, total: int, *, quiet: bool) -> None:
        self.total, self.quiet = total, quiet
        self.bar: Any = None
        self.task: Any = None

    def __enter__(self) -> _Bar:
        if not self.quiet and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self.bar = Progress(
                TextColumn("campaign"),
                MofNCompleteColumn(),
                BarColumn(),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                console=Console(stderr=True),
            )
            self.bar.start()
            self.task = self.bar.add_task("study", total=self.total)
        return self

    def __call__(self, done: int) -> None:
        if self.bar is not None:
            self.bar.update(self.task, completed=done)

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            with contextlib.suppress(Exception):
                self.bar.stop()
