"""The one place where the runtime reaches into the simulated rig (`sim_devices`).

Everything else in `daq` works on run files and drivers and never sees the true geometry.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calib import Geometry
from daq.runfile import write_run


def synthesize_run(
    out: str | Path, nominal: Geometry, n_postures: int, seed: int, errors: str = "table1"
) -> dict:
    """Write a synthetic campaign of the simulated rig to `out`; returns a short summary.

    errors: "table1" (a true rig with Table-I-like errors) or "none" (truth = nominal).
    """
    from sim_devices import ErrorModel, synthesize  # imported here: only simulated paths need it

    model = ErrorModel() if errors == "table1" else ErrorModel.none()
    camp = synthesize(nominal, n_postures, seed, errors=model)
    write_run(
        out,
        nominal,
        camp.measurements,
        camp.valid,
        truth=camp.truth,
        extra={"sim/pose_true": camp.pose_true},
        attrs={"source": "synth", "seed": seed, "sim_errors": errors},
    )
    return {"n_postures": n_postures, "n_valid": int(np.sum(camp.valid)), "seed": seed}
