"""Hover trim, linearisation and zero-order-hold discretisation.

Trim (symmetric, erratum 6): 4 f(u*) = m g, so
    u* = (-k2 + sqrt(k2^2 - 4 k1 (k3 - m g / 4))) / (2 k1)
(the q2 offsets cancel in the yaw sum of a balanced X layout, so the trim has no yaw torque).

ZOH: with M = [[A, B], [0, 0]] Ts, expm(M) = [[Ad, Bd], [0, I]], which needs no inverse of A
(the paper's A_c is singular).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from flightctl.model.dynamics import jacobians
from flightctl.model.layout import NU, NX
from flightctl.vehicle import Vehicle


def hover_trim(vehicle: Vehicle) -> np.ndarray:
    """The symmetric hover command u* (4 equal entries) with 4 f(u*) = m g."""
    u = float(vehicle.command_for_thrust(vehicle.weight_n / 4.0))
    return np.full(NU, u)


def discretize_zoh(A: np.ndarray, B: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation: Ad = e^{A Ts}, Bd = int_0^Ts e^{A s} ds B."""
    n, m = B.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = A
    block[:n, n:] = B
    e = expm(block * ts)
    return e[:n, :n], e[:n, n:]


@dataclass(frozen=True)
class LinearModel:
    """x_{k+1} - x* = Ad (x_k - x*) + Bd (u_k - u*) about hover x* = 0, u* = trim."""

    ts: float
    trim_u: np.ndarray
    A: np.ndarray
    B: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray


def hover_model(vehicle: Vehicle, ts: float = 0.01) -> LinearModel:
    """Linearise at hover (x = 0, u = trim) and discretise with sample time ``ts`` [s]."""
    if not ts > 0:
        raise ValueError(f"sample time must be positive, got {ts}")
    u0 = hover_trim(vehicle)
    A, B = jacobians(vehicle, np.zeros(NX), u0)
    Ad, Bd = discretize_zoh(A, B, ts)
    return LinearModel(ts=ts, trim_u=u0, A=A, B=B, Ad=Ad, Bd=Bd)
