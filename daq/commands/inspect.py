"""`daq inspect RUN.h5`: what a run file holds."""

from __future__ import annotations

import argparse
from typing import Any


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("inspect", parents=[common], help="summarise a run file")
    s.add_argument("run", metavar="RUN.h5")
    s.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from daq.runfile import list_datasets, read_run

    data = read_run(args.run)
    attrs = data.attrs
    print(
        f"{data.path}: {attrs.get('format')} v{attrs.get('format_version')}, "
        f"created {attrs.get('created', '?')}"
    )
    for k, v in sorted(attrs.items()):
        if k not in ("format", "format_version", "created"):
            print(f"  {k} = {v}")
    n = len(data.measurements)
    print(
        f"  postures: {n}, valid {int(np.sum(data.valid))}, "
        f"finite {int(np.sum(data.measurements.finite()))}"
    )
    print(
        f"  nominal: {data.nominal.name}, L0 = {data.nominal.L0:.4f} m; "
        f"truth stored: {data.truth is not None}"
    )
    for ds in list_datasets(args.run):
        units = f"  [{ds.units}]" if ds.units else ""
        print(f"  /{ds.name}  {ds.shape} {ds.dtype}{units}")
    for name in data.calibrations:
        print(f"  calibration {name}")
    return 0
