"""The posture table the identifier works on, and the sensor noise it is weighted by."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True, eq=False)
class Measurements:
    """One row per measured posture (SI units, radians).

    joints (N, 6) measured slider positions; lvdt (N,) LVDT reading Lm; alpha, beta (N,)
    inclinations; phi (N,) rotary encoder angle; pose_cmd (N, 6) commanded pose, used only as a
    starting guess.
    """

    joints: np.ndarray
    lvdt: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    phi: np.ndarray
    pose_cmd: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = np.asarray(self.joints).shape[0]
        shapes = {
            "joints": (n, 6),
            "lvdt": (n,),
            "alpha": (n,),
            "beta": (n,),
            "phi": (n,),
        }
        if self.pose_cmd is not None:
            shapes["pose_cmd"] = (n, 6)
        for name, shape in shapes.items():
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != shape:
                raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return self.joints.shape[0]

    def finite(self) -> np.ndarray:
        """Rows (N,) where every reading is a finite number."""
        ok = np.all(np.isfinite(self.joints), axis=1)
        for arr in (self.lvdt, self.alpha, self.beta, self.phi):
            ok &= np.isfinite(arr)
        if self.pose_cmd is not None:
            ok &= np.all(np.isfinite(self.pose_cmd), axis=1)
        return ok

    def subset(self, rows: np.ndarray) -> Measurements:
        """The rows selected by an index array or boolean mask."""
        return Measurements(
            self.joints[rows],
            self.lvdt[rows],
            self.alpha[rows],
            self.beta[rows],
            self.phi[rows],
            None if self.pose_cmd is None else self.pose_cmd[rows],
        )


@dataclasses.dataclass(frozen=True)
class SensorNoise:
    """One-sigma noise of each reading, used to weight the identification (GLS).

    Defaults follow the rig's sensor table, a quantizer of step q counting q / sqrt(12): a slider
    count of 4 um (1.2 um) plus the servo's jitter at the sampling instant, about 2 um; the panel
    meter's 5 um digits with the LVDT's own noise, 3 um; 100 uV on a 10 V/g inclinometer, 10 urad;
    one count of the 128000-count rotary encoder (10 arcsec), 14 urad. Only the ratios matter for
    the estimate; the covariance is scaled by the fit's own residual (sigma2).
    """

    joint: float = 2e-6
    lvdt: float = 3e-6
    inclination: float = 1e-5
    phi: float = 1.4e-5
