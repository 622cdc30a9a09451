"""The true pose and the device's readings as the sliders move: exact where it matters, cheap in
between.

Forward kinematics of the true robot and the inverse of the device equation cost about a
millisecond each per posture (a damped Newton in numpy), which at the rig's pose rate (250 Hz)
was most of a simulated second's CPU. `PoseTracker` solves them exactly at a reference and
follows the sliders to first order from there (the pose Jacobian and the device's Jacobian at
the reference), solving again when the sliders leave a span around the reference:

- while any axis's reference moves: SPAN (3 mm of any slider); the second-order error was
  measured at up to about 0.2 mm (in slider terms) on large random moves (the robot is moving,
  nothing is measured; near the device's end stops the rig solves exactly every time, see
  `sim_devices.limits`);
- once the references have stopped (settling, acquiring): FINE (10 um), an error below 1 nm;
- when the sliders stop changing altogether: exact (one more solve).

Not modelled: nothing is lost but the second-order term; a solve that fails (the robot cannot
assemble) keeps the last pose and is reported by the caller.
"""

from __future__ import annotations

import numpy as np

from calib import Geometry, device_readings, forward_kinematics
from calib.device import device_position_jacobian
from calib.kinematics import pose_jacobian

SPAN = 3e-3  # m
FINE = 1e-5  # m


class PoseTracker:
    """pose (6,) and readings (lvdt, alpha, beta) of the true rig at the sliders last given."""

    def __init__(self, truth: Geometry, pose: np.ndarray) -> None:
        self.truth = truth
        self.pose = np.asarray(pose, dtype=float).copy()
        self.readings = (0.0, 0.0, 0.0)
        self.solves = 0
        self._ref_lam = np.full(6, np.nan)
        self._ref_pose = self.pose.copy()
        self._ref_readings = np.zeros(3)
        self._map = np.zeros((9, 6))  # d(pose, lvdt, alpha, beta)/d(sliders) at the reference
        self._last = np.full(6, np.nan)
        self._exact = False

    def update(self, lam: np.ndarray, moving: bool) -> bool:
        """Follow the sliders `lam`; `moving`: whether any axis's reference is moving. Returns
        False when the robot cannot assemble there (the last pose is kept)."""
        if np.all(np.abs(lam - self._last) < 1e-10):
            if self._exact:
                return True
            return self._solve(lam)  # at rest: exact
        self._last = lam.copy()
        d = lam - self._ref_lam
        span = SPAN if moving else FINE
        if not np.all(np.abs(d) <= span):
            return self._solve(lam)
        x = self._map @ d
        self.pose = self._ref_pose + x[:6]
        r = self._ref_readings + x[6:]
        self.readings = (float(r[0]), float(r[1]), float(r[2]))
        self._exact = False
        return True

    def _solve(self, lam: np.ndarray) -> bool:
        fk = forward_kinematics(self.truth, lam[None], self.pose[None])
        if not fk.converged[0]:
            return False
        self.solves += 1
        pose = fk.poses[0]
        L, a, b = device_readings(self.truth, pose[None, :3])
        dx_dlam = np.linalg.inv(pose_jacobian(self.truth, pose[None])[0])
        jd = device_position_jacobian(self.truth, L, a, b)
        dp_dr = np.stack([jd.d_lvdt[0], jd.d_alpha[0], jd.d_beta[0]], axis=1)  # (3, 3)
        self._map[:6] = dx_dlam
        self._map[6:] = np.linalg.solve(dp_dr, dx_dlam[:3])
        self._ref_lam, self._ref_pose = lam.copy(), pose
        self._ref_readings = np.array([L[0], a[0], b[0]])
        self.pose = pose.copy()
        self.readings = (float(L[0]), float(a[0]), float(b[0]))
        self._last, self._exact = lam.copy(), True
        return True
