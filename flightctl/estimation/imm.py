"""The turn filter as a two-mode interacting multiple model (IMM, filterpy's IMMEstimator):
one estimator for a deck that drives straight or circles steadily and one that manoeuvres,
so noisy fixes are averaged hard while the deck is steady without losing a turn when it comes.

Both modes are the turn UKF of :mod:`flightctl.estimation.turn` on the same state
x = [px, py, vx, vy, w, w_dot, a_t] and fix z = [p_xy, v_xy]; they differ only in process noise:

- agile: the turn filter's own (:class:`~flightctl.estimation.turn.TurnFilterConfig`);
- steady: near-constant speed and turn rate (``ImmConfig.steady_*``): a straight, or a circle.

Per fix, over the time dt since the last one, with the mode switch probability
p = 1 - exp(-dt / dwell_s) (Markov matrix M = [[1 - p, p], [p, 1 - p]]):

    cbar_j = sum_i M_ij mu_i,              omega_ij = M_ij mu_i / cbar_j,
    x0_j = sum_i omega_ij x_i,             P0_j = sum_i omega_ij (P_i + (x_i - x0_j)(x_i - x0_j)'),
    each mode j: predict x0_j, P0_j over dt, update with z; L_j = N(y_j; 0, S_j),
    mu_j = cbar_j L_j / sum_k cbar_k L_k,
    x = sum_j mu_j x_j,                    P = sum_j mu_j (P_j + (x_j - x)(x_j - x)').

The combined (x, P) is what the gate, the preview and the route model read, like the single
filter's. Why: with a 10 Hz beacon of 5 cm/s velocity noise the agile filter alone let the
noise through (deck velocity off by 17 cm/s rms on a straight line), and the drone chasing it
never settled within the descent gates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import IMMEstimator

from flightctl.estimation.turn import (
    HORIZONTAL,
    VERTICAL,
    TurnFilterConfig,
    TurnPredictor,
    clamp_turn,
    reset_covariance,
    turn_process_noise,
    turn_ukf,
)


@dataclass(frozen=True)
class ImmConfig:
    steady_accel_sigma_mps2: float = 0.05   # white acceleration on [p, v] of a steady deck
    steady_turn_jerk_sigma: float = 0.05    # its turn rate barely changes [rad/s^3]
    steady_tangential_jerk_sigma: float = 0.1   # nor its speed [m/s^3]
    dwell_s: float = 2.0                    # mean time between mode switches
    steady_prior: float = 0.5               # P(steady) at a (re)start


class ImmTurnPredictor(TurnPredictor):
    """The turn predictor with the two-mode IMM of the module docstring."""

    def __init__(self, cfg: TurnFilterConfig | None = None,
                 imm: ImmConfig | None = None) -> None:
        super().__init__(cfg or TurnFilterConfig())
        self.imm_cfg = imm or ImmConfig()
        self.agile, self.steady = turn_ukf(self.R_h), turn_ukf(self.R_h)
        self.ukf = IMMEstimator([self.agile, self.steady], self._start_mu(),
                                self._switching(0.1))

    def _start_mu(self) -> np.ndarray:
        p = self.imm_cfg.steady_prior
        return np.array([1.0 - p, p])

    def _switching(self, dt: float) -> np.ndarray:
        p = 1.0 - math.exp(-max(dt, 0.0) / self.imm_cfg.dwell_s)
        return np.array([[1.0 - p, p], [p, 1.0 - p]])

    @property
    def steady_probability(self) -> float:
        """The IMM's probability that the deck moves steadily (straight or circling)."""
        return float(self.ukf.mu[1])

    def _reset(self, t_s: float, z: np.ndarray) -> None:
        x0 = np.r_[z[HORIZONTAL], 0.0, 0.0, 0.0]
        for f in (self.agile, self.steady):
            f.x, f.P = x0.copy(), reset_covariance(self.R_h)
        imm = self.ukf
        imm.mu = self._start_mu()
        imm.M = self._switching(0.1)
        imm._compute_mixing_probabilities()
        imm._compute_state_estimate()
        self.vertical.reset(z[VERTICAL])
        self.t_fix = t_s

    def _predict_horizontal(self, dt: float) -> None:
        c, m = self.cfg, self.imm_cfg
        self.agile.Q = turn_process_noise(dt, c.accel_sigma_mps2, c.turn_jerk_sigma,
                                          c.tangential_jerk_sigma)
        self.steady.Q = turn_process_noise(dt, m.steady_accel_sigma_mps2,
                                           m.steady_turn_jerk_sigma,
                                           m.steady_tangential_jerk_sigma)
        imm = self.ukf
        imm.M = self._switching(dt)
        imm._compute_mixing_probabilities()   # omega from this interval's switching
        imm.predict(dt)                       # each mode's UKF: predict(dt=dt)

    def _update_horizontal(self, z_h: np.ndarray, r_h: np.ndarray) -> None:
        for f in (self.agile, self.steady):
            f.R = r_h
        self.ukf.update(z_h)
        for f in (self.agile, self.steady):
            clamp_turn(f.x)
            f.R = self.R_h
        self.ukf._compute_state_estimate()
