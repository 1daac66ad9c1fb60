"""The onboard estimate when the position comes from outside (motion capture over the radio).

A Crazyflie with no positioning deck only knows where it is from the external positions the
ground station sends (crtp_localization_service.c: CRTP port 6, channel 0 ``x, y, z``
float32, or channel 1 type 8 ``EXT_POSE``), which its Kalman filter fuses with the IMU. This
is that filter reduced to what the ground station sees, position and velocity per world axis
(kalman_core.c's structure and defaults, not trace-checked against it):

    predict, every PREDICT_DT_S with a the mean of the accelerations measured since the last:
        p += v dt + a dt^2 / 2,   v += a dt
        P = F P F^T + diag((q dt^2)^2, (q dt)^2),   F = [[1, dt], [0, 1]]
        q = procNoiseAcc: 0.5 m/s^2 (x, y), 1.0 m/s^2 (z)
    update, for each external position z (stdDev s = locSrv.extPosStdDev, 0.01 m):
        K = P H^T / (H P H^T + s^2),  H = [1, 0];  x += K (z - p);  P = (I - K H) P
    P's diagonal is kept within [1e-6, 100] (MIN_COVARIANCE, MAX_COVARIANCE).

It starts at the origin with a position std of 100 m (x, y) and 1 m (z), the firmware's
``stdDevInitialPosition``: until external positions arrive, ``kalman.varX`` stays at its cap
and the ground station's preflight sees no positioning system.
"""

from __future__ import annotations

import math

PREDICT_DT_S = 0.01              # the firmware's PREDICT_RATE, 100 Hz
PROC_NOISE_ACC = (0.5, 0.5, 1.0)
INITIAL_POS_STD = (100.0, 100.0, 1.0)
INITIAL_VEL_STD = 0.01
MIN_COVARIANCE, MAX_COVARIANCE = 1e-6, 100.0
EXT_POS_STD_M = 0.01
EXT_QUAT_STD = 4.5e-3


class ExternalPositionEstimator:
    """Per-axis (position, velocity) Kalman filter fed by the IMU and external positions."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """``kalman.resetEstimation``: back to the origin and the initial uncertainty."""
        self.pos = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self.p_pp = [min(s * s, MAX_COVARIANCE) for s in INITIAL_POS_STD]
        self.p_pv = [0.0, 0.0, 0.0]
        self.p_vv = [INITIAL_VEL_STD ** 2] * 3
        self.updates = 0
        self.last_update_ms: int | None = None

    def predict(self, acc_world: tuple[float, float, float], dt: float = PREDICT_DT_S) -> None:
        for i in range(3):
            a = acc_world[i]
            self.pos[i] += self.vel[i] * dt + 0.5 * a * dt * dt
            self.vel[i] += a * dt
            q = PROC_NOISE_ACC[i]
            pp, pv, vv = self.p_pp[i], self.p_pv[i], self.p_vv[i]
            self.p_pp[i] = pp + 2 * dt * pv + dt * dt * vv + (q * dt * dt) ** 2
            self.p_pv[i] = pv + dt * vv
            self.p_vv[i] = vv + (q * dt) ** 2
            self._bound(i)

    def update(self, z: tuple[float, float, float], std_m: float, now_ms: int) -> None:
        if not all(math.isfinite(v) for v in z) or not (std_m > 0 and math.isfinite(std_m)):
            return      # the firmware's Kalman would take it and diverge; counted by the caller
        r = std_m * std_m
        for i in range(3):
            pp, pv, vv = self.p_pp[i], self.p_pv[i], self.p_vv[i]
            s = pp + r
            k0, k1 = pp / s, pv / s
            innovation = z[i] - self.pos[i]
            self.pos[i] += k0 * innovation
            self.vel[i] += k1 * innovation
            self.p_pp[i] = pp - k0 * pp
            self.p_pv[i] = pv - k0 * pv
            self.p_vv[i] = vv - k1 * pv
            self._bound(i)
        self.updates += 1
        self.last_update_ms = now_ms

    def _bound(self, i: int) -> None:
        for name in ("p_pp", "p_vv"):
            values = getattr(self, name)
            v = values[i]
            values[i] = MAX_COVARIANCE if (math.isnan(v) or v > MAX_COVARIANCE) \
                else max(v, MIN_COVARIANCE)
        if math.isnan(self.p_pv[i]) or abs(self.p_pv[i]) > MAX_COVARIANCE:
            self.p_pv[i] = math.copysign(MAX_COVARIANCE, self.p_pv[i]) \
                if not math.isnan(self.p_pv[i]) else 0.0
