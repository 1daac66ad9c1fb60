"""The deck's height: an interacting multiple-model estimator (filterpy IMMEstimator) of a level
deck and a climbing or sinking one, both linear Kalman filters on x = [pz, vz] (world ENU up),
fused from the fix's height and vertical speed z = [pz, vz].

    level:     pz' = pz + w_z,        vz' = 0 + w_v     (Q = diag(q_l dt, s_l^2))
    climbing:  pz' = pz + vz dt,      vz' = vz          (white acceleration a:
               Q = a^2 [[dt^3/3, dt^2/2], [dt^2/2, dt]])

with the Markov switching matrix M = [[p, 1 - p], [1 - p, p]]. Why two models: a deck that is
level in fact (a rover on a floor) has vz = 0, and a filter that must also estimate vz from
fixes carries that estimate's error into the height as it extrapolates (with the beacon's 4 cm
vertical noise at 10 Hz: 1.0 cm rms instead of the 0.3-0.9 cm of a plain average). A car on a
hill or a heaving hull has vz != 0, which the level model's likelihood rejects within a few
fixes, and the climbing model carries on as before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.kalman import IMMEstimator, KalmanFilter

from flightctl.estimation.gaussian import WrittenOutLikelihood


class _GaussianKalmanFilter(WrittenOutLikelihood, KalmanFilter):
    """filterpy's linear KF with the written-out measurement log-likelihood
    (:mod:`flightctl.estimation.gaussian`)."""


@dataclass(frozen=True)
class VerticalConfig:
    height_sigma_m: float = 0.04        # fix height noise
    speed_sigma_mps: float = 0.02       # fix vertical-speed noise
    climb_accel_sigma_mps2: float = 0.1  # climbing model: white vertical acceleration
    level_drift_m_per_sqrt_s: float = 0.001   # level model: height random walk
    level_speed_sigma_mps: float = 0.001      # level model: how still "level" is
    stay_probability: float = 0.99      # per fix, of keeping the current model


class VerticalFilter:
    """Fuse (time, height, vertical speed) fixes; expose the combined [pz, vz] and its
    covariance."""

    def __init__(self, cfg: VerticalConfig = VerticalConfig()) -> None:
        self.cfg = cfg
        r = np.diag([cfg.height_sigma_m ** 2, cfg.speed_sigma_mps ** 2])
        self.level, self.climb = _GaussianKalmanFilter(2, 2), _GaussianKalmanFilter(2, 2)
        for kf in (self.level, self.climb):
            kf.H = np.eye(2)
            kf.R = r.copy()
        self.level.F = np.array([[1.0, 0.0], [0.0, 0.0]])
        p = cfg.stay_probability
        self._switch = np.array([[p, 1.0 - p], [1.0 - p, p]])
        self.imm: IMMEstimator | None = None

    @property
    def R(self) -> np.ndarray:
        return self.climb.R

    def reset(self, z: np.ndarray) -> None:
        """Start on a fix: each model at the fix (the level one at vz = 0), even odds."""
        for kf in (self.level, self.climb):
            kf.x = np.array([float(z[0]), float(z[1])])
            kf.P = kf.R.copy()
        self.level.x[1] = 0.0
        self.imm = IMMEstimator([self.level, self.climb], np.array([0.5, 0.5]), self._switch)

    def predict(self, dt: float) -> None:
        """Both models forward by ``dt``, mixed by the switching probabilities."""
        assert self.imm is not None, "reset() first"
        c = self.cfg
        self.level.Q = np.diag([c.level_drift_m_per_sqrt_s ** 2 * dt,
                                c.level_speed_sigma_mps ** 2])
        self.climb.F = np.array([[1.0, dt], [0.0, 1.0]])
        self.climb.Q = c.climb_accel_sigma_mps2 ** 2 * np.array(
            [[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
        self.imm.predict()

    def update(self, z: np.ndarray) -> None:
        assert self.imm is not None, "reset() first"
        self.imm.update(np.asarray(z, float))

    @property
    def x(self) -> np.ndarray:
        """Combined [pz, vz] (after the last predict or update)."""
        assert self.imm is not None, "reset() first"
        return self.imm.x

    @property
    def P(self) -> np.ndarray:
        assert self.imm is not None, "reset() first"
        return self.imm.P

    @property
    def level_probability(self) -> float:
        """How sure the filter is that the deck is level."""
        return float(self.imm.mu[0]) if self.imm is not None else 0.5
