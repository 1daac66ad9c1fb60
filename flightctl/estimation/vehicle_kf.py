"""Vehicle translational Kalman filter (filterpy), fed by noisy position/velocity measurements.

Per axis a position-velocity model driven by the acceleration the commanded thrust produces
along the measured attitude, a = R(eta) e3 T(u)/m - g e3, with white acceleration noise:

    x = [p, v] (6, world ENU),   x_{k+1} = F x_k + G a_k + w,   F = [[I, Ts I], [0, I]],
    G = [Ts^2/2 I; Ts I],        z = [p, v] + n,   n ~ N(0, diag(sp^2 I, sv^2 I)).

Attitude and body rates pass through from the onboard estimate (they are not noisy here).
"""

from __future__ import annotations

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from scipy.linalg import block_diag

from flightctl.model.dynamics import rotation_zyx
from flightctl.vehicle import Vehicle


class VehicleKalmanFilter:
    """Filters p and v of the 12-state vector (see the module docstring)."""

    def __init__(self, vehicle: Vehicle, ts: float, pos_sigma_m: float, vel_sigma_mps: float,
                 accel_noise_mps2: float = 1.5) -> None:
        self.vehicle = vehicle
        self.ts = ts
        kf = KalmanFilter(dim_x=6, dim_z=6, dim_u=3)
        eye = np.eye(3)
        kf.F = np.block([[eye, ts * eye], [np.zeros((3, 3)), eye]])
        kf.B = np.vstack([0.5 * ts * ts * eye, ts * eye])
        kf.H = np.eye(6)
        kf.R = np.diag([pos_sigma_m ** 2] * 3 + [vel_sigma_mps ** 2] * 3)
        q1 = Q_discrete_white_noise(dim=2, dt=ts, var=accel_noise_mps2 ** 2)
        # Reorder the per-axis [p, v] blocks into [p_xyz, v_xyz].
        Q = block_diag(q1, q1, q1)
        order = [0, 2, 4, 1, 3, 5]
        kf.Q = Q[np.ix_(order, order)]
        kf.P = np.diag([pos_sigma_m ** 2] * 3 + [vel_sigma_mps ** 2] * 3)
        self.kf = kf
        self._initialised = False

    def update(self, measured: np.ndarray, u_applied: np.ndarray) -> np.ndarray:
        """One step: predict with the last command's acceleration, update with the measurement
        (12-vector in the model's layout). Returns the filtered 12-vector."""
        kf = self.kf
        if not self._initialised:
            kf.x = measured[:6].reshape(6, 1).copy()
            self._initialised = True
        else:
            v = self.vehicle
            thrust = float(np.sum(v.thrust_n(np.asarray(u_applied))))
            acc = rotation_zyx(*measured[6:9])[:, 2] * thrust / v.mass_kg
            acc[2] -= v.gravity_mps2
            kf.predict(u=acc.reshape(3, 1))
            kf.update(measured[:6].reshape(6, 1))
        out = measured.copy()
        out[:6] = kf.x[:, 0]
        return out

    @property
    def position_variance(self) -> np.ndarray:
        return np.diag(self.kf.P)[:3].copy()
