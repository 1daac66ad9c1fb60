"""Platform estimator for a manoeuvring ground vehicle: an unscented Kalman filter (filterpy)
on a turn model with a varying turn rate and speed, run at the fix rate, with innovation gating,
latency compensation (fixes are fused at their measurement time) and prediction of position,
velocity and acceleration over the MPC horizon.

Horizontal state x = [px, py, vx, vy, w, w_dot, a_t] (world ENU; w the turn rate [rad/s], a_t
the tangential acceleration [m/s^2]). With speed V = |v_xy| and heading h:

    V' = a_t,   h' = w,   w' = w_dot,   (w_dot, a_t: random walks)
    p_xy' = V [cos h, sin h]
    a_xy = a_t [cos h, sin h] + V w [-sin h, cos h]

integrated with midpoint substeps of at most ``SUBSTEP_S``. The height is a separate linear
filter (:mod:`flightctl.estimation.vertical`: level or climbing deck); the two are gated
together: a fix [p, v] whose squared Mahalanobis distance over all six components exceeds
``gate_chi2`` is rejected (a glitch) and counted (see :mod:`flightctl.estimation.gate`), and a
covariance that stops being positive definite restarts the filter on the fix instead of
raising.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from flightctl.estimation.gate import GATE_CHI2_6DOF, GlitchGate
from flightctl.estimation.vertical import VerticalConfig, VerticalFilter

NX = 7
HORIZONTAL = [0, 1, 3, 4]      # [px, py, vx, vy] of a fix z = [p, v]
VERTICAL = [2, 5]             # [pz, vz]
MAX_TURN_RATE = 8.0           # rad/s
MAX_TURN_ACCEL = 60.0         # rad/s^2
SUBSTEP_S = 0.02
MIN_TURN_SPEED = 0.05         # m/s: below this the heading is undefined; no turning


def turn_propagate(x: np.ndarray, dt: float,
                   prior: tuple[float, float] | None = None) -> np.ndarray:
    """The turn motion over ``dt`` (module docstring). With ``prior`` = (w0, tau) the turn rate
    relaxes to the prior mean instead of being extrapolated by its rate w_dot (kept in the
    state, not used): w(t) = w0 + (w - w0) exp(-t / tau), the prediction the preview uses with
    a turn-rate prior."""
    px, py, vx, vy, w, wd, at = (float(v) for v in x)
    V = math.hypot(vx, vy)
    if V < MIN_TURN_SPEED:
        return np.array([px + vx * dt, py + vy * dt, vx, vy, w, wd, at])
    h = math.atan2(vy, vx)
    n = max(1, math.ceil(abs(dt) / SUBSTEP_S))
    step = dt / n
    if prior is not None:
        w0, tau_s = prior
        half, full = math.exp(-0.5 * step / tau_s), math.exp(-step / tau_s)
    for _ in range(n):
        wm = w + 0.5 * wd * step if prior is None else w0 + (w - w0) * half
        hm = h + 0.5 * wm * step
        Vm = max(V + 0.5 * at * step, 0.0)
        px += Vm * math.cos(hm) * step
        py += Vm * math.sin(hm) * step
        h += wm * step
        w = w + wd * step if prior is None else w0 + (w - w0) * full
        V = max(V + at * step, 0.0)
    return np.array([px, py, V * math.cos(h), V * math.sin(h), w, wd, at])


@dataclass(frozen=True)
class TurnFilterConfig:
    pos_sigma_m: float = 0.02
    vel_sigma_mps: float = 0.02
    vertical_sigma_m: float | None = None   # None: as horizontal (GPS: typically 2x)
    accel_sigma_mps2: float = 0.5      # white acceleration on p, v (unmodelled motion)
    # The climbing-deck model's vertical white acceleration (the vertical filter's; None:
    # accel_sigma_mps2). A deck on wheels or a hull moves up and down far more gently than it
    # turns: with the horizontal 0.5 m/s^2 the flat ellipse kept 1.4 cm of vertical error.
    vertical_accel_sigma_mps2: float | None = 0.1
    turn_jerk_sigma: float = 60.0      # rad/s^3, random walk on w_dot
    tangential_jerk_sigma: float = 3.0  # m/s^3, random walk on a_t
    gate_chi2: float = GATE_CHI2_6DOF
    # Turn-rate prior of the prediction (None: extrapolate w with its rate w_dot): the turn
    # rate relaxes with this time constant to its own long-run mean, learned over
    # turn_prior_mean_s. For a platform that keeps circling (the paper's ellipse: mean
    # 2.6 rad/s, 1 to 8 rad/s) this halves the preview's acceleration error at 10 Hz.
    turn_prior_tau_s: float | None = None
    turn_prior_mean_s: float = 2.5

    @classmethod
    def road(cls, sigma_h_m: float = 0.02, sigma_v_m: float = 0.04,
             sigma_vel_mps: float = 0.02) -> TurnFilterConfig:
        """A road vehicle (the recorded car): slow turn-rate changes, brisk speed changes
        (chosen on the Visnjan track, tools/beacon_prediction.py)."""
        return cls(sigma_h_m, sigma_vel_mps, sigma_v_m, accel_sigma_mps2=0.5,
                   turn_jerk_sigma=0.3, tangential_jerk_sigma=3.0)


class TurnPredictor:
    """Fuse fixes (position and velocity with their measurement time) and predict ahead."""

    def __init__(self, cfg: TurnFilterConfig = TurnFilterConfig()) -> None:
        self.cfg = cfg
        points = MerweScaledSigmaPoints(NX, alpha=0.3, beta=2.0, kappa=0.0)
        ukf = UnscentedKalmanFilter(dim_x=NX, dim_z=4, dt=0.1, fx=turn_propagate,
                                    hx=lambda x: x[:4], points=points)
        ukf.R = np.diag([cfg.pos_sigma_m ** 2] * 2 + [cfg.vel_sigma_mps ** 2] * 2)
        self.ukf = ukf
        sz = cfg.pos_sigma_m if cfg.vertical_sigma_m is None else cfg.vertical_sigma_m
        a_z = cfg.accel_sigma_mps2 if cfg.vertical_accel_sigma_mps2 is None \
            else cfg.vertical_accel_sigma_mps2
        self.vertical = VerticalFilter(VerticalConfig(
            height_sigma_m=sz, speed_sigma_mps=cfg.vel_sigma_mps, climb_accel_sigma_mps2=a_z))
        self.t_fix: float | None = None
        self.rejected = 0
        self.accepted = 0
        self.resets = 0
        self.gate = GlitchGate(cfg.gate_chi2)
        self.turn_mean = 0.0            # the prior's mean turn rate [rad/s]

    def _reset(self, t_s: float, z: np.ndarray) -> None:
        """Restart on a fix z = [p, v]: no turn, the fix's position and velocity."""
        self.ukf.x = np.r_[z[HORIZONTAL], 0.0, 0.0, 0.0]
        self.ukf.P = np.diag([*np.diag(self.ukf.R), 4.0, 100.0, 1.0])
        self.vertical.reset(z[VERTICAL])
        self.t_fix = t_s

    def _q(self, dt: float) -> np.ndarray:
        """Process noise over dt: white acceleration on [p, v] per horizontal axis, integrated
        random walks on [w, w_dot] and on a_t."""
        c = self.cfg
        q = np.zeros((NX, NX))
        sa = c.accel_sigma_mps2 ** 2
        for i in range(2):
            q[i, i] = sa * dt ** 3 / 3
            q[i, i + 2] = q[i + 2, i] = sa * dt ** 2 / 2
            q[i + 2, i + 2] = sa * dt
        sj = c.turn_jerk_sigma ** 2
        q[4, 4], q[4, 5], q[5, 4], q[5, 5] = sj * dt ** 3 / 3, sj * dt ** 2 / 2, \
            sj * dt ** 2 / 2, sj * dt
        q[6, 6] = c.tangential_jerk_sigma ** 2 * dt
        return q

    def update(self, t_s: float, pos: np.ndarray, vel: np.ndarray) -> bool:
        """Fuse a fix measured at ``t_s``; return False when it is rejected (non-finite, out of
        order, or gated out as a glitch)."""
        z = np.r_[pos, vel]
        if not np.all(np.isfinite(z)):
            self.rejected += 1
            return False
        if self.t_fix is None:
            self._reset(t_s, z)
            self.accepted += 1
            return True
        dt = t_s - self.t_fix
        if dt <= 0:
            self.rejected += 1
            return False
        ukf = self.ukf
        try:
            ukf.Q = self._q(dt)
            ukf.predict(dt=dt)
            vert = self.vertical
            vert.predict(dt)
            self.t_fix = t_s
            innovation = np.r_[z[HORIZONTAL] - ukf.x[:4], z[VERTICAL] - vert.x]
            s = np.zeros((6, 6))
            s[:4, :4] = ukf.P[:4, :4] + ukf.R
            s[4:, 4:] = vert.P + vert.R
            verdict = self.gate.decide(innovation, s)
            if verdict == "drop":
                self.rejected += 1
                return False
            if verdict == "restart":
                self.resets += 1
                self._reset(t_s, z)
                self.accepted += 1
                return True
            ukf.update(z[HORIZONTAL])
            vert.update(z[VERTICAL])
        except np.linalg.LinAlgError:
            # The covariance lost positive definiteness (a violent manoeuvre): start over.
            self.resets += 1
            self._reset(t_s, z)
            self.accepted += 1
            return True

        ukf.x[4] = max(-MAX_TURN_RATE, min(MAX_TURN_RATE, ukf.x[4]))
        ukf.x[5] = max(-MAX_TURN_ACCEL, min(MAX_TURN_ACCEL, ukf.x[5]))
        self.turn_mean += min(1.0, dt / self.cfg.turn_prior_mean_s) * (ukf.x[4] - self.turn_mean)
        self.accepted += 1
        return True

    def _propagate(self, x: np.ndarray, dt: float) -> np.ndarray:
        tau = self.cfg.turn_prior_tau_s
        if tau is None:
            return turn_propagate(x, dt)
        return turn_propagate(x, dt, (self.turn_mean, tau))

    @property
    def turn_rate(self) -> float:
        return float(self.ukf.x[4])

    def height(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The deck's height and vertical speed at times ``t`` from the vertical filter's last
        fix: pz + vz (t - t_fix), vz."""
        if self.t_fix is None:
            raise RuntimeError("no platform fix fused yet")
        pz, vz = (float(v) for v in self.vertical.x)
        t = np.asarray(t, float)
        return pz + vz * (t - self.t_fix), np.full(t.shape, vz)

    def predict(self, t0_s: float, steps: int, ts: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration at t0 + k ts, k = 0..steps (each (steps+1, 3)),
        propagated from the last fused fix."""
        if self.t_fix is None:
            raise RuntimeError("no platform fix fused yet")
        n = steps + 1
        pos, vel, acc = np.empty((n, 3)), np.empty((n, 3)), np.zeros((n, 3))
        t0 = max(t0_s, self.t_fix)
        xk = self._propagate(self.ukf.x, t0 - self.t_fix)
        for k in range(n):
            if k:
                xk = self._propagate(xk, ts)
            pos[k, :2], vel[k, :2] = xk[0:2], xk[2:4]
            V = math.hypot(xk[2], xk[3])
            if V >= MIN_TURN_SPEED:
                c, s = xk[2] / V, xk[3] / V
                acc[k, 0] = xk[6] * c - V * xk[4] * s
                acc[k, 1] = xk[6] * s + V * xk[4] * c
        pos[:, 2], vel[:, 2] = self.height(t0 + ts * np.arange(n))
        return pos, vel, acc
