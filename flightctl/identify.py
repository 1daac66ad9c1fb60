"""Identify the closed onboard attitude loop from a logged step response.

Model (first order plus dead time): y'(t) = (u(t - d) - y(t)) / tau, simulated on the log's
time grid with u held between samples. ``fit_attitude_loop`` minimises the squared output error
over (tau, d) with scipy's bounded least squares and reports the residual RMS.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares


@dataclass(frozen=True)
class AttitudeFit:
    tau_s: float
    dead_time_s: float
    rms_rad: float
    samples: int


def simulate_first_order(t: np.ndarray, u: np.ndarray, tau: float, dead: float,
                         y0: float = 0.0) -> np.ndarray:
    """y on the grid t for input u (zero-order hold), delayed by ``dead``."""
    y = np.empty_like(t, dtype=float)
    y[0] = y0
    for k in range(1, t.size):
        dt = t[k] - t[k - 1]
        uk = float(np.interp(t[k - 1] - dead, t, u, left=u[0]))
        a = np.exp(-dt / tau)
        y[k] = a * y[k - 1] + (1 - a) * uk
    return y


def fit_attitude_loop(t: np.ndarray, u: np.ndarray, y: np.ndarray) -> AttitudeFit:
    """Fit (tau, d) to a step response: angle command ``u`` and measured angle ``y`` [rad]."""
    t, u, y = (np.asarray(a, float) for a in (t, u, y))
    if t.size < 10 or np.ptp(u) <= 0:
        raise ValueError("need at least 10 samples and a command that changes")

    def residual(p: np.ndarray) -> np.ndarray:
        return simulate_first_order(t, u, p[0], p[1], y[0]) - y

    sol = least_squares(residual, x0=[0.15, 0.01], bounds=([0.01, 0.0], [1.0, 0.2]))
    r = residual(sol.x)
    return AttitudeFit(float(sol.x[0]), float(sol.x[1]), float(np.sqrt(np.mean(r * r))),
                       int(t.size))
