"""Constant-velocity platform filter (filterpy KalmanFilter): the baseline the turn model is
measured against.

State x = [p, v] (world ENU), white-acceleration process noise of spectral density q per axis:

    F(dt) = [[I, dt I], [0, I]],   Q(dt) = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]],

measurements z = [p, v]. Fixes are fused at their measurement time; a fix whose squared
Mahalanobis distance exceeds the gate is rejected as a glitch
(:mod:`flightctl.estimation.gate`). Prediction is straight-line:
p(t) = p + v (t - t_fix), a = 0.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter

from flightctl.estimation.gate import GATE_CHI2_6DOF, GlitchGate


class ConstantVelocityPredictor:
    def __init__(self, pos_sigma_m: float = 0.02, vel_sigma_mps: float = 0.02,
                 accel_sigma_mps2: float = 1.0, gate_chi2: float = GATE_CHI2_6DOF,
                 vertical_sigma_m: float | None = None) -> None:
        kf = KalmanFilter(dim_x=6, dim_z=6)
        kf.H = np.eye(6)
        sz = pos_sigma_m if vertical_sigma_m is None else vertical_sigma_m
        kf.R = np.diag([pos_sigma_m ** 2] * 2 + [sz ** 2] + [vel_sigma_mps ** 2] * 3)
        self.kf, self.q, self.gate = kf, accel_sigma_mps2 ** 2, GlitchGate(gate_chi2)
        self.t_fix: float | None = None
        self.accepted = self.rejected = 0

    def _model(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        eye = np.eye(3)
        F = np.block([[eye, dt * eye], [np.zeros((3, 3)), eye]])
        Q = self.q * np.block([[dt ** 3 / 3 * eye, dt ** 2 / 2 * eye],
                               [dt ** 2 / 2 * eye, dt * eye]])
        return F, Q

    def update(self, t_s: float, pos: np.ndarray, vel: np.ndarray) -> bool:
        z = np.r_[pos, vel]
        if not np.all(np.isfinite(z)) or (self.t_fix is not None and t_s <= self.t_fix):
            self.rejected += 1
            return False
        verdict = "restart"  # the first fix starts the filter
        if self.t_fix is not None:
            F, Q = self._model(t_s - self.t_fix)
            self.kf.predict(F=F, Q=Q)
            verdict = self.gate.decide(z - self.kf.x[:, 0], self.kf.P + self.kf.R)
        self.t_fix = t_s
        if verdict == "restart":
            self.kf.x = z.reshape(6, 1).copy()
            self.kf.P = self.kf.R.copy()
            self.accepted += 1
            return True
        if verdict == "drop":
            self.rejected += 1
            return False
        self.kf.update(z.reshape(6, 1))
        self.accepted += 1
        return True

    def predict(self, t0_s: float, steps: int, ts: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.t_fix is None:
            raise RuntimeError("no platform fix fused yet")
        x = self.kf.x[:, 0]
        tk = (t0_s - self.t_fix) + np.arange(steps + 1) * ts
        pos = x[0:3] + np.outer(tk, x[3:6])
        vel = np.tile(x[3:6], (steps + 1, 1))
        return pos, vel, np.zeros((steps + 1, 3))
