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
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from flightctl.estimation.gate import GATE_CHI2_6DOF, GlitchGate
from flightctl.estimation.gaussian import WrittenOutLikelihood
from flightctl.estimation.vertical import VerticalConfig, VerticalFilter

NX = 7
HORIZONTAL = [0, 1, 3, 4]      # [px, py, vx, vy] of a fix z = [p, v]
VERTICAL = [2, 5]             # [pz, vz]
MAX_TURN_RATE = 8.0           # rad/s
MAX_TURN_ACCEL = 60.0         # rad/s^2
SUBSTEP_S = 0.02
MIN_TURN_SPEED = 0.05         # m/s: below this the heading is undefined; no turning


def turn_track(x: np.ndarray, h: np.ndarray, prior: tuple[float, float] | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The turn motion (module docstring) of each row of ``x`` (m, 7) integrated with the
    midpoint rule over the substeps ``h`` (J,): horizontal position px + i py, heading H,
    speed V and turn rate w at the J + 1 substep boundaries, each (m, J + 1). The midpoint
    recursion in closed form, with T_j = h_0 + .. + h_{j-1}:

        w_j = w + w' T_j                  (prior (w0, tau): w0 + (w - w0) e^(-T_j / tau)),
        wm_j = w_j + w' h_j / 2           (prior: w0 + (w_j - w0) e^(-h_j / (2 tau))),
        V_j = max(V + a_t T_j, 0),        Vm_j = max(V_j + a_t h_j / 2, 0),
        H_{j+1} = H_j + wm_j h_j,         p_{j+1} = p_j + Vm_j e^(i (H_j + wm_j h_j / 2)) h_j.

    (V_j needs no recursion: once a decelerating deck stops it stays stopped.) With
    ``prior`` the turn rate relaxes to the prior mean instead of being extrapolated by its
    rate w' (kept in the state, not used): the prediction the preview uses with a turn-rate
    prior."""
    px, py, vx, vy, w, wd, at = (x[:, i:i + 1] for i in range(NX))
    t = _running_sum(h)
    if prior is None:
        rate = w + wd * t
        rate_mid = rate[:, :-1] + 0.5 * wd * h
    else:
        w0, tau_s = prior
        rate = w0 + (w - w0) * np.exp(-t / tau_s)
        rate_mid = w0 + (rate[:, :-1] - w0) * np.exp(-0.5 * h / tau_s)
    turn = rate_mid * h
    heading = np.arctan2(vy, vx) + _running_sum(turn)
    speeds = np.maximum(np.hypot(vx, vy) + at * t, 0.0)
    travel = np.maximum(speeds[:, :-1] + 0.5 * at * h, 0.0) * h
    step = travel * np.exp(1j * (heading[:, :-1] + 0.5 * turn))
    return px + 1j * py + _running_sum(step), heading, speeds, rate


def _running_sum(a: np.ndarray) -> np.ndarray:
    """[0, a_0, a_0 + a_1, .., a_0 + .. + a_{J-1}] along the last axis (length J + 1)."""
    out = np.zeros((*a.shape[:-1], a.shape[-1] + 1), a.dtype)
    np.cumsum(a, axis=-1, out=out[..., 1:])
    return out


def _substeps(dt: float) -> np.ndarray:
    """dt split into equal substeps of at most ``SUBSTEP_S`` (at least one)."""
    n = max(1, math.ceil(abs(dt) / SUBSTEP_S))
    return np.full(n, dt / n)


def turn_propagate_rows(x: np.ndarray, dt: float,
                        prior: tuple[float, float] | None = None) -> np.ndarray:
    """Each row of ``x`` (m, 7) moved by the turn motion over ``dt`` (:func:`turn_track`);
    a row slower than ``MIN_TURN_SPEED`` (no heading) moves straight at its velocity."""
    x = np.asarray(x, float)
    xy, heading, speeds, rate = turn_track(x, _substeps(dt), prior)
    out = x.copy()
    out[:, 0], out[:, 1] = xy[:, -1].real, xy[:, -1].imag
    out[:, 2], out[:, 3] = speeds[:, -1] * np.cos(heading[:, -1]), \
        speeds[:, -1] * np.sin(heading[:, -1])
    out[:, 4] = rate[:, -1]
    slow = np.hypot(x[:, 2], x[:, 3]) < MIN_TURN_SPEED
    if slow.any():
        out[slow] = x[slow]
        out[slow, 0:2] += x[slow, 2:4] * dt
    return out


class _ArraySigmaPoints(MerweScaledSigmaPoints):
    """filterpy's scaled sigma points built as one array, [x; x + U; x - U] with U the upper
    Cholesky factor, U'U = (lambda + n) P, lambda = alpha^2 (n + kappa) - n (filterpy builds
    them a row per Python statement: 0.1 ms for n = 7). Its weights are filterpy's. A state or
    covariance that is not finite raises LinAlgError like one that is not positive definite
    (numpy's Cholesky passes NaN through where filterpy's, scipy's, raised)."""

    def sigma_points(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        n = self.n
        x = np.asarray(x, float).reshape(n)
        P = np.asarray(P, float)
        if not (np.isfinite(P).all() and np.isfinite(x).all()):
            raise np.linalg.LinAlgError("non-finite state or covariance")
        lam = self.alpha ** 2 * (n + self.kappa) - n
        u = np.linalg.cholesky((lam + n) * P).T
        return np.vstack((x, x + u, x - u))


class _RowsUKF(WrittenOutLikelihood, UnscentedKalmanFilter):
    """filterpy's UKF with the process model applied to every sigma point in one call of a
    rows function (``fx_rows(sigmas, dt)``), not one Python call per point: 15 points of the
    turn model over a 0.1 s fix interval cost 1 ms one at a time; the fix likelihood the IMM
    weighs its modes by is written out (:mod:`flightctl.estimation.gaussian`)."""

    def __init__(self, fx_rows: Callable[[np.ndarray, float], np.ndarray],
                 **kwargs: Any) -> None:
        super().__init__(fx=lambda x, dt: fx_rows(x[None, :], dt)[0], **kwargs)
        self.fx_rows = fx_rows

    def compute_process_sigmas(self, dt: float, fx: Any = None, **fx_args: Any) -> None:
        if fx is not None or fx_args:
            super().compute_process_sigmas(dt, fx, **fx_args)
            return
        self.sigmas_f[:] = self.fx_rows(self.points_fn.sigma_points(self.x, self.P), dt)

    def cross_variance(self, x: np.ndarray, z: np.ndarray, sigmas_f: np.ndarray,
                       sigmas_h: np.ndarray) -> np.ndarray:
        """P_xz = sum_i Wc_i (X_i - x)(Z_i - z)' as one product (plain residuals: the
        filter is built with filterpy's default subtraction)."""
        return ((sigmas_f - x) * self.Wc[:, None]).T @ (sigmas_h - z)


def turn_ukf(r_h: np.ndarray) -> _RowsUKF:
    """The horizontal turn UKF (filterpy, scaled sigma points) with fix noise ``r_h``."""
    points = _ArraySigmaPoints(NX, alpha=0.3, beta=2.0, kappa=0.0)
    ukf = _RowsUKF(turn_propagate_rows, dim_x=NX, dim_z=4, dt=0.1,
                   hx=lambda x: x[:4], points=points)
    ukf.R = r_h.copy()
    return ukf


def reset_covariance(r_h: np.ndarray) -> np.ndarray:
    """The covariance a restart on a fix begins with: the fix's for [p, v], then turn rate
    2 rad/s, its rate 10 rad/s^2, tangential acceleration 1 m/s^2 (1 sigma)."""
    return np.diag([*np.diag(r_h), 4.0, 100.0, 1.0])


def turn_process_noise(dt: float, accel_sigma: float, turn_jerk_sigma: float,
                       tangential_jerk_sigma: float) -> np.ndarray:
    """Process noise over dt: white acceleration (accel_sigma^2 per s) on [p, v] per
    horizontal axis, [[dt^3/3, dt^2/2], [dt^2/2, dt]] sa; the same integrated random walk on
    [w, w_dot] with turn_jerk_sigma; a random walk on a_t, tangential_jerk_sigma^2 dt."""
    q = np.zeros((NX, NX))
    sa = accel_sigma ** 2
    for i in range(2):
        q[i, i] = sa * dt ** 3 / 3
        q[i, i + 2] = q[i + 2, i] = sa * dt ** 2 / 2
        q[i + 2, i + 2] = sa * dt
    sj = turn_jerk_sigma ** 2
    q[4, 4], q[4, 5], q[5, 4], q[5, 5] = sj * dt ** 3 / 3, sj * dt ** 2 / 2, \
        sj * dt ** 2 / 2, sj * dt
    q[6, 6] = tangential_jerk_sigma ** 2 * dt
    return q


def clamp_turn(x: np.ndarray) -> None:
    """Hold the turn rate within MAX_TURN_RATE and its rate within MAX_TURN_ACCEL (in place)."""
    x[4] = max(-MAX_TURN_RATE, min(MAX_TURN_RATE, x[4]))
    x[5] = max(-MAX_TURN_ACCEL, min(MAX_TURN_ACCEL, x[5]))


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
    # Random walk on w_dot [rad/s^3]. It was 60: on a straight line at 1 m/s the sigma points
    # it spreads curve, the predicted progress along the track falls short, and the filter made
    # it up with a_t = +0.5 m/s^2 on average: the preview ran 5-10 % fast, the drone 5.7 cm
    # ahead of the deck, and a 10 Hz beacon on the line never passed the 3 cm DESCEND gate.
    # At 20 the line lands and the ellipse's estimate and tracking are unchanged.
    turn_jerk_sigma: float = 20.0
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
        self.R_h = np.diag([cfg.pos_sigma_m ** 2] * 2 + [cfg.vel_sigma_mps ** 2] * 2)
        """The horizontal fix's noise covariance, z = [px, py, vx, vy]."""
        self.ukf: Any = turn_ukf(self.R_h)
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
        self.ukf.P = reset_covariance(self.R_h)
        self.vertical.reset(z[VERTICAL])
        self.t_fix = t_s

    def _q(self, dt: float) -> np.ndarray:
        c = self.cfg
        return turn_process_noise(dt, c.accel_sigma_mps2, c.turn_jerk_sigma,
                                  c.tangential_jerk_sigma)

    def _predict_horizontal(self, dt: float) -> None:
        """The horizontal filter's prior over dt."""
        self.ukf.Q = self._q(dt)
        self.ukf.predict(dt=dt)

    def _update_horizontal(self, z_h: np.ndarray, r_h: np.ndarray) -> None:
        """Fuse the horizontal fix [px, py, vx, vy] with noise ``r_h``; clamp the turn rate
        and its rate."""
        self.ukf.update(z_h, R=r_h)
        clamp_turn(self.ukf.x)

    def fix_noise(self, pos_sigma_m: float | None) -> np.ndarray:
        """The horizontal fix noise: R_h, with the position variance the source reported when
        that is worse, max(sigma, pos_sigma_m)^2 (a source never makes the filter surer than
        its configuration)."""
        if pos_sigma_m is None or not pos_sigma_m > self.cfg.pos_sigma_m:
            return self.R_h
        r = self.R_h.copy()
        r[0, 0] = r[1, 1] = pos_sigma_m ** 2
        return r

    def update(self, t_s: float, pos: np.ndarray, vel: np.ndarray,
               pos_sigma_m: float | None = None) -> bool:
        """Fuse a fix measured at ``t_s`` (horizontal accuracy ``pos_sigma_m`` where the
        source reports one, :meth:`fix_noise`); return False when it is rejected (non-finite,
        out of order, or gated out as a glitch)."""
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
        try:
            self._predict_horizontal(dt)
            ukf, vert = self.ukf, self.vertical
            vert.predict(dt)
            self.t_fix = t_s
            innovation = np.r_[z[HORIZONTAL] - ukf.x[:4], z[VERTICAL] - vert.x]
            r_h = self.fix_noise(pos_sigma_m)
            s = np.zeros((6, 6))
            s[:4, :4] = ukf.P[:4, :4] + r_h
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
            self._update_horizontal(z[HORIZONTAL], r_h)
            vert.update(z[VERTICAL])
        except np.linalg.LinAlgError:
            # The covariance lost positive definiteness (a violent manoeuvre): start over.
            self.resets += 1
            self._reset(t_s, z)
            self.accepted += 1
            return True

        self.turn_mean += min(1.0, dt / self.cfg.turn_prior_mean_s) * (self.turn_rate
                                                                       - self.turn_mean)
        self.accepted += 1
        return True

    def _prior(self) -> tuple[float, float] | None:
        tau = self.cfg.turn_prior_tau_s
        return None if tau is None else (self.turn_mean, tau)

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

    def preview_start(self, t0_s: float, ts: float) -> float:
        """The time row 0 of ``predict(t0_s, _, ts)`` stands for (never before the fix)."""
        if self.t_fix is None:
            raise RuntimeError("no platform fix fused yet")
        return max(t0_s, self.t_fix)

    def predict(self, t0_s: float, steps: int, ts: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration at t0 + k ts, k = 0..steps (each (steps+1, 3)),
        propagated from the last fused fix in one :func:`turn_track` (substeps of at most
        ``SUBSTEP_S`` to t0, then within each ts), with a_xy = a_t [cos H, sin H] +
        V w [-sin H, cos H]. From the first k whose speed is below ``MIN_TURN_SPEED`` (no
        heading) the deck goes straight on at that velocity, with no acceleration."""
        if self.t_fix is None:
            raise RuntimeError("no platform fix fused yet")
        n = steps + 1
        pos, vel, acc = np.empty((n, 3)), np.empty((n, 3)), np.zeros((n, 3))
        t0 = max(t0_s, self.t_fix)
        x = np.asarray(self.ukf.x, float)
        pos[:, 2], vel[:, 2] = self.height(t0 + ts * np.arange(n))
        lead = t0 - self.t_fix
        if math.hypot(x[2], x[3]) < MIN_TURN_SPEED:
            pos[:, :2] = x[0:2] + np.outer(lead + ts * np.arange(n), x[2:4])
            vel[:, :2] = x[2:4]
            return pos, vel, acc
        to_t0, per_step = _substeps(lead), _substeps(ts)
        xy, heading, speeds, rate = turn_track(
            x[None, :], np.concatenate((to_t0, np.tile(per_step, steps))), self._prior())
        at_k = to_t0.size + per_step.size * np.arange(n)
        c, s, v = np.cos(heading[0, at_k]), np.sin(heading[0, at_k]), speeds[0, at_k]
        pos[:, 0], pos[:, 1] = xy[0, at_k].real, xy[0, at_k].imag
        vel[:, 0], vel[:, 1] = v * c, v * s
        turning = v * rate[0, at_k]
        acc[:, 0], acc[:, 1] = x[6] * c - turning * s, x[6] * s + turning * c
        slow = np.flatnonzero(v < MIN_TURN_SPEED)
        if slow.size:
            k = int(slow[0])
            pos[k:, :2] = pos[k, :2] + np.outer(ts * np.arange(n - k), vel[k, :2])
            vel[k:, :2] = vel[k, :2]
            acc[k:, :2] = 0.0
        return pos, vel, acc
