"""Platform estimator and predictor: where the deck will be over the MPC horizon.

Filter (filterpy): per axis constant-jerk model with white snap noise,
x = [p, v, a, j] (12, world ENU), measurements z = [p, v] (position and velocity fix).

Prediction over k = 0..N (the reference preview) with a coordinated-turn extrapolation in the
horizontal plane, from the filtered speed V, heading h, turn rate w = (v x a)_z / V^2, its rate
w' = (v x j)_z / V^2 - 2 w (v . a) / V^2 and tangential acceleration a_t = (v . a) / V:

    w(t) = w0 + w' t + w'' t^2 / 2,  h(t) = h0 + int w,  V(t) = V0 + a_t t,
    p'(t) = V(t) [cos h, sin h],  a(t) = a_t [cos h, sin h] + V(t) w(t) [-sin h, cos h].

w'' is 0 unless the fixes are clean (or ``turn_rate_window`` is given): then w, w' and w''
come from a Savitzky-Golay fit (degree 4) over the last ``turn_rate_window`` filtered turn
rates, one per fix. A tight turn whose curvature peaks within the horizon (the paper's
ellipse: w from 1 to 8 rad/s and back within 0.3 s, |w''| up to 1150 rad/s^3) is mispredicted
by several m/s^2 at 0.1 s without the w'' term.

and constant acceleration vertically. Below 5 cm/s the heading is meaningless and the whole
prediction is constant-acceleration.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.signal import savgol_coeffs

from flightctl.estimation.gate import GlitchGate

MIN_TURN_SPEED_MPS = 0.05
MAX_TURN_RATE_RADPS = 12.0
MAX_TURN_JERK_RADPS3 = 2000.0
TURN_RATE_FIT_DEGREE = 4
CLEAN_FIX_TURN_RATE_WINDOW = 10  # chosen by a sweep on the ellipse: 8-12 all converge by 1.6 s


class PlatformPredictor:
    """Kalman filter on position/velocity fixes plus coordinated-turn prediction."""

    def __init__(self, ts: float, pos_sigma_m: float, vel_sigma_mps: float,
                 snap_noise: float | None = None, max_turn_accel: float = 60.0,
                 turn_rate_window: int | None = None) -> None:
        self.ts = ts
        self.max_turn_accel = max_turn_accel
        clean = vel_sigma_mps < 1e-3
        if snap_noise is None:
            # Clean fixes let the filter follow fast manoeuvres; noisy ones need smoothing.
            snap_noise = 400.0 if clean else 0.5
        if turn_rate_window is None:
            # Differentiating the turn rate twice needs clean fixes: with noisy ones w'' is noise.
            turn_rate_window = CLEAN_FIX_TURN_RATE_WINDOW if clean else 0
        self._turn_fit: np.ndarray | None = None
        if turn_rate_window:
            if turn_rate_window <= TURN_RATE_FIT_DEGREE:
                raise ValueError(f"turn_rate_window must exceed {TURN_RATE_FIT_DEGREE}, "
                                 f"got {turn_rate_window}")
            # Rows: w, w', w'' at the newest sample, as dot products with the window.
            self._turn_fit = np.vstack([
                savgol_coeffs(turn_rate_window, TURN_RATE_FIT_DEGREE, deriv=d, delta=ts,
                              pos=turn_rate_window - 1, use="dot") for d in range(3)])
        self._turn_rates: list[float] = []
        self._grids: dict[tuple[int, float], np.ndarray] = {}
        kf = KalmanFilter(dim_x=12, dim_z=6)
        self._snap = snap_noise
        self._models: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        kf.F, kf.Q = self._model(ts)
        kf.H = np.hstack([np.eye(6), np.zeros((6, 6))])
        kf.R = np.diag([max(pos_sigma_m, 1e-4) ** 2] * 3 + [max(vel_sigma_mps, 1e-4) ** 2] * 3)
        self._P0 = np.diag([1.0] * 6 + [25.0] * 3 + [100.0] * 3)
        kf.P = self._P0.copy()
        self.kf = kf
        self._initialised = False

    def _model(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(F, Q) of the constant-jerk model over dt (cached per 0.1 ms). Per axis
        F4 = [[1, dt, dt^2/2, dt^3/6], [0, 1, dt, dt^2/2], [0, 0, 1, dt], [0, 0, 0, 1]] and the
        discrete white-snap noise Q4 = s^2 g g' with g = [dt^3/6, dt^2/2, dt, 1] (filterpy's
        Q_discrete_white_noise, dim 4); the state order [p_xyz, v_xyz, a_xyz, j_xyz] makes
        F = F4 kron I3, Q = Q4 kron I3. Built directly (15 us): fixes over the radio come at
        jittered intervals, and the block-diagonal-and-permute build cost 0.1 ms a new dt."""
        key = round(dt * 1e4)
        model = self._models.get(key)
        if model is None:
            t2, t3 = dt * dt / 2.0, dt ** 3 / 6.0
            per_axis_F = np.array([[1.0, dt, t2, t3], [0.0, 1.0, dt, t2], [0.0, 0.0, 1.0, dt],
                                   [0.0, 0.0, 0.0, 1.0]])
            g = np.array([t3, t2, dt, 1.0])
            eye = np.eye(3)
            model = (np.kron(per_axis_F, eye), np.kron(self._snap ** 2 * np.outer(g, g), eye))
            self._models[key] = model
        return model

    def update(self, pos: np.ndarray, vel: np.ndarray, dt: float | None = None,
               gate: GlitchGate | None = None) -> bool:
        """Predict over ``dt`` (default one tick) and fuse a fix (position [m], velocity
        [m/s], world ENU). Fixes that do not come exactly one tick apart need their real dt,
        or the filter's clock drifts from the fixes' and the estimate lags the deck. A fix the
        ``gate`` rejects is not fused (False returned; the prediction stands)."""
        z = np.concatenate((pos, vel)).reshape(6, 1)
        kf = self.kf
        if not self._initialised:
            kf.x = np.concatenate((z[:, 0], np.zeros(6))).reshape(12, 1)
            self._initialised = True
            return True
        F, Q = self._model(self.ts if dt is None else dt)
        kf.predict(F=F, Q=Q)
        kf.update(z)
        if gate is not None:
            # The gate reads the innovation y and S^-1 filterpy's update computed; a fix it
            # does not pass is undone back to the prior filterpy kept (x_prior, P_prior).
            y = kf.y[:, 0]
            verdict = gate.decide_distance(float(y @ kf.SI @ y))
            if verdict != "fuse":
                kf.x, kf.P = kf.x_prior.copy(), kf.P_prior.copy()
                self._turn_rates.clear()
            if verdict == "drop":
                return False
            if verdict == "restart":
                kf.P = self._P0.copy()
                self._initialised = False
                return self.update(pos, vel)
        self._record_turn_rate(dt)
        return True

    def _record_turn_rate(self, dt: float | None) -> None:
        """Append this fix's filtered turn rate to the fit window; the fit assumes samples one
        tick apart at speed, so a gap, an uneven step or a slow deck starts the window over."""
        if self._turn_fit is None:
            return
        _, v, a = self.state
        speed2 = v[0] ** 2 + v[1] ** 2
        if speed2 < MIN_TURN_SPEED_MPS ** 2:
            self._turn_rates.clear()
            return
        if dt is not None and abs(dt - self.ts) > 0.1 * self.ts:
            self._turn_rates.clear()
        self._turn_rates.append(float((v[0] * a[1] - v[1] * a[0]) / speed2))
        del self._turn_rates[:-self._turn_fit.shape[1]]

    def turn_rate_derivatives(self) -> tuple[float, float, float] | None:
        """(w, w', w'') at the newest fix from the fit window [rad/s, rad/s^2, rad/s^3], or
        None while the window is not full (or the fit is off)."""
        if self._turn_fit is None or len(self._turn_rates) < self._turn_fit.shape[1]:
            return None
        w, w1, w2 = self._turn_fit @ np.asarray(self._turn_rates)
        return float(w), float(w1), float(w2)

    def warm_up(self) -> None:
        """One predict and update of a scratch copy of the filter (made at the first call,
        then fed its own predicted fix): filterpy's code paths run without touching the real
        filter (see :meth:`flightctl.loop.FlightLoop.warm_up`)."""
        if self._scratch is None:
            self._scratch = copy.deepcopy(self.kf)
        scratch = self._scratch
        F, Q = self._model(self.ts)
        scratch.predict(F=F, Q=Q)
        scratch.update(scratch.x[:6].copy())

    _scratch: KalmanFilter | None = None

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Filtered position, velocity and acceleration."""
        x = self.kf.x[:, 0]
        return x[0:3].copy(), x[3:6].copy(), x[6:9].copy()

    @property
    def jerk(self) -> np.ndarray:
        return self.kf.x[9:12, 0].copy()

    def predict(self, steps: int, ts: float | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration at k = 0..steps (each (steps+1, 3)).

        The turn is integrated with midpoint steps, in closed form over k: with
        w_m,k = w(t_k + dt/2), h_{k+1} = h_k + w_m,k dt, h_m,k = h_k + w_m,k dt / 2 and
        V(t) = max(V0 + a_t t, 0), the horizontal position, velocity and acceleration as
        complex numbers x + i y are
            p_{k+1} = p_k + V(t_k + dt/2) e^{i h_m,k} dt,   v_k = V(t_k) e^{i h_k},
            a_k = (a_t + i V(t_k) w(t_k)) e^{i h_k}.
        w and V are evaluated on the half-step grid t = j dt / 2 (even j: t_k, odd: the
        midpoints), so one exp gives every heading's direction."""
        dt = self.ts if ts is None else ts
        p0, v0, a0 = self.state
        n = steps + 1
        pos = np.empty((n, 3))
        vel = np.empty((n, 3))
        acc = np.empty((n, 3))
        half = self._half_grid(n, dt)     # t = j dt / 2, j = 0 .. 2n - 1
        tk = half[0::2]
        pos[:, 2] = p0[2] + tk * (v0[2] + 0.5 * a0[2] * tk)
        vel[:, 2] = v0[2] + a0[2] * tk
        acc[:, 2] = a0[2]
        speed = math.hypot(v0[0], v0[1])
        if speed < MIN_TURN_SPEED_MPS:
            for i in range(2):
                pos[:, i] = p0[i] + tk * (v0[i] + 0.5 * a0[i] * tk)
                vel[:, i] = v0[i] + a0[i] * tk
                acc[:, i] = a0[i]
            return pos, vel, acc
        heading = math.atan2(v0[1], v0[0])
        a_t, w, w_dot, w_ddot = self._turn(speed, v0, a0)
        rate = self._turn_rate_at(half, w, w_dot, w_ddot)
        speed_at = np.maximum(speed + a_t * half, 0.0)
        turn = rate[1::2] * dt                       # w_m,k dt
        angle = np.empty(2 * n)                      # h_k at even j, h_m,k at odd j
        angle[0] = 0.0
        np.cumsum(turn[:-1], out=angle[2::2])
        angle[1::2] = angle[0::2] + 0.5 * turn
        direction = np.exp(1j * (angle + heading))
        at_k = direction[0::2]
        step = speed_at[1::2] * direction[1::2] * dt
        xy = np.empty(n, complex)
        xy[0] = 0.0
        np.cumsum(step[:-1], out=xy[1:])
        xy += complex(p0[0], p0[1])
        v_xy = speed_at[0::2] * at_k
        a_xy = (a_t + 1j * (speed_at[0::2] * rate[0::2])) * at_k
        pos[:, 0], pos[:, 1] = xy.real, xy.imag
        vel[:, 0], vel[:, 1] = v_xy.real, v_xy.imag
        acc[:, 0], acc[:, 1] = a_xy.real, a_xy.imag
        return pos, vel, acc

    def horizontal_acc_norm(self, steps: int, ts: float | None = None) -> np.ndarray:
        """|a_xy| at k = 0..steps of :meth:`predict`'s turn, without the headings: in the
        turn's own frame a = (a_t, V(t) w(t)), so |a_xy| = sqrt(a_t^2 + (V(t) w(t))^2)."""
        dt = self.ts if ts is None else ts
        _, v0, a0 = self.state
        speed = math.hypot(v0[0], v0[1])
        if speed < MIN_TURN_SPEED_MPS:
            return np.full(steps + 1, math.hypot(a0[0], a0[1]))
        a_t, w, w_dot, w_ddot = self._turn(speed, v0, a0)
        tk = self._half_grid(steps + 1, dt)[0::2]
        return np.hypot(a_t, np.maximum(speed + a_t * tk, 0.0)
                        * self._turn_rate_at(tk, w, w_dot, w_ddot))

    def _turn(self, speed: float, v0: np.ndarray, a0: np.ndarray
              ) -> tuple[float, float, float, float]:
        """(a_t, w, w', w'') of the module docstring, each bounded to what a deck can do."""
        a_t = (v0[0] * a0[0] + v0[1] * a0[1]) / speed
        fitted = self.turn_rate_derivatives()
        if fitted is None:
            j0 = self.jerk
            v2 = speed ** 2
            w = (v0[0] * a0[1] - v0[1] * a0[0]) / v2
            w_dot = (v0[0] * j0[1] - v0[1] * j0[0]) / v2 - 2.0 * w * a_t / speed
            w_ddot = 0.0
        else:
            w, w_dot, w_ddot = fitted
        w = max(-MAX_TURN_RATE_RADPS, min(MAX_TURN_RATE_RADPS, w))
        w_dot = max(-self.max_turn_accel, min(self.max_turn_accel, w_dot))
        w_ddot = max(-MAX_TURN_JERK_RADPS3, min(MAX_TURN_JERK_RADPS3, w_ddot))
        return float(a_t), float(w), float(w_dot), float(w_ddot)

    def _half_grid(self, n: int, dt: float) -> np.ndarray:
        """t = j dt / 2 for j = 0 .. 2n - 1 (cached per (n, dt); read-only)."""
        key = (n, dt)
        grid = self._grids.get(key)
        if grid is None:
            grid = np.arange(2 * n) * (0.5 * dt)
            grid.flags.writeable = False
            self._grids[key] = grid
        return grid

    @staticmethod
    def _turn_rate_at(t: np.ndarray, w: float, w_dot: float, w_ddot: float) -> np.ndarray:
        """w(t) = w + w' t + w'' t^2 / 2, bounded to the turn rates a deck can have."""
        return np.clip(w + t * (w_dot + 0.5 * w_ddot * t), -MAX_TURN_RATE_RADPS,
                       MAX_TURN_RATE_RADPS)


MAX_FIX_GAP_S = 1.0


class JerkPredictor:
    """:class:`PlatformPredictor` behind the fix-time interface of the turn predictor: one fix
    per control tick (the paper's setup, where it is the better model); a fix older than
    ``now`` is extrapolated by whole ticks. With noisy fixes it follows manoeuvres harder
    (snap noise 50) than the bare predictor: the flight loop caps the acceleration it feeds
    forward, which keeps the occasional noisy spike harmless."""

    def __init__(self, ts: float, pos_sigma_m: float, vel_sigma_mps: float) -> None:
        self.ts = ts
        snap = 400.0 if vel_sigma_mps < 1e-3 else 50.0
        self.p = PlatformPredictor(ts, pos_sigma_m, vel_sigma_mps, snap_noise=snap)
        self.t_fix: float | None = None
        self.rejected = 0
        self.accepted = 0
        self.gate = GlitchGate()

    def update(self, t_s: float, pos: np.ndarray, vel: np.ndarray,
               pos_sigma_m: float | None = None) -> bool:
        """Fuse a fix measured at ``t_s``. ``pos_sigma_m`` is not used: this filter is for
        exact fixes every tick (the paper's setup)."""
        if not (np.isfinite(pos).all() and np.isfinite(vel).all()) or \
                (self.t_fix is not None and t_s <= self.t_fix):
            self.rejected += 1
            return False
        # Predict over the real time since the last fix (a skipped fix, a 10.5 ms period):
        # stepping one nominal tick per fix lets the filter's clock drift and the estimate lag.
        dt = None if self.t_fix is None else min(t_s - self.t_fix, MAX_FIX_GAP_S)
        fused = self.p.update(pos, vel, dt, self.gate)
        self.t_fix = t_s
        if not fused:
            self.rejected += 1
            return False
        self.accepted += 1
        return True

    def warm_up(self) -> None:
        self.p.warm_up()

    def predict(self, t0_s: float, steps: int, ts: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        lag = self._lag(t0_s, ts)
        pos, vel, acc = self.p.predict(steps + lag, ts)
        return pos[lag:], vel[lag:], acc[lag:]

    def preview_start(self, t0_s: float, ts: float) -> float:
        """The time row 0 of ``predict(t0_s, _, ts)`` stands for: the newest fix plus the
        whole steps of ``ts`` nearest ``t0_s``."""
        lag = self._lag(t0_s, ts)   # raises before any fix
        assert self.t_fix is not None
        return self.t_fix + lag * ts

    def horizontal_acc_norms(self, t0_s: float, steps: int, ts: float) -> np.ndarray:
        """|a_xy| at :meth:`predict`'s k = 0..steps, from the turn's closed form."""
        lag = self._lag(t0_s, ts)
        return self.p.horizontal_acc_norm(steps + lag, ts)[lag:]

    def _lag(self, t0_s: float, ts: float) -> int:
        """Whole steps of ``ts`` from the newest fix to ``t0_s``."""
        if self.t_fix is None:
            raise RuntimeError("no platform fix fused yet")
        return max(0, round((t0_s - self.t_fix) / ts))


def horizontal_acc_norms(predictor: Any, t0_s: float, steps: int, ts: float) -> np.ndarray:
    """|a_xy(t0 + k ts)|, k = 0..steps, of a platform predictor's prediction (the jerk
    predictor's closed form when it is one: no headings, no positions). Row k does not
    depend on ``steps``: a longer call's first rows are a shorter call's."""
    if isinstance(predictor, JerkPredictor):
        return predictor.horizontal_acc_norms(t0_s, steps, ts)
    _, _, acc = predictor.predict(t0_s, steps, ts)
    return np.hypot(acc[:, 0], acc[:, 1])


def peak_horizontal_acc(predictor: Any, t0_s: float, steps: int, ts: float) -> float:
    """max_k |a_xy(t0 + k ts)|, k = 0..steps (:func:`horizontal_acc_norms`)."""
    return float(np.max(horizontal_acc_norms(predictor, t0_s, steps, ts)))
