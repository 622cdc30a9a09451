"""`daq inspect RUN.h5`: what a run file holds."""

from __future__ import annotations

import argparse
from typing import Any

from daq.commands import args as types


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("inspect", parents=[common], help="summarise a run file")
    s.add_argument("run", type=types.path, metavar="RUN.h5")
    s.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from daq.console import shown
    from daq.runfile import list_datasets, read_run

    data = read_run(args.run)
    datasets = list_datasets(args.run)  # both reads before any line is printed
    attrs = data.attrs
    print(
        f"{shown(data.path)}: {shown(attrs.get('format'))} v{shown(attrs.get('format_version'))}, "
        f"created {shown(attrs.get('created', '?'))}"
    )
    for k, v in sorted(attrs.items()):
        if k not in ("format", "format_version", "created"):
            print(f"  {shown(k)} = {shown(v)}")
    n = len(data.measurements)
    print(
        f"  postures: {n}, valid {int(np.sum(data.valid))}, "
        f"finite {int(np.sum(data.measurements.finite()))}"
    )
    print(
        f"  nominal: {shown(data.nominal.name)}, L0 = {data.nominal.L0:.4f} m; "
        f"truth stored: {data.truth is not None}"
    )
    if data.open_for_writing:
        print("  open for writing (or its writer stopped without closing it)")
    for ds in datasets:
        units = f"  [{shown(ds.units)}]" if ds.units else ""
        print(f"  /{shown(ds.name)}  {ds.shape} {ds.dtype}{units}")
    for name in data.calibrations:
        print(f"  calibration {shown(name)}")
    return 0
