"""Platform predictor for a deck that repeats its route: a periodic model learned from its own
past fixes, in front of a local predictor (the turn UKF) that it falls back to.

A deck going round a closed course (a rover on a test loop, a boat circling, the paper's
ellipse) comes back to where it was one lap period P earlier. No local model can see a tight
turn 0.1-0.2 s ahead at 10 Hz (the ellipse turns 0.8 rad between fixes); the previous laps can.

Period. Over the newest ``match_window_s`` of fixes, the mismatch with the history shifted by
a lag L,

    J(L) = mean_i |p_i - p(t_i - L)|^2 + tau^2 |v_i - v(t_i - L)|^2   (tau = 0.1 s, horizontal),

is evaluated on a grid of lags (history linearly interpolated; while a model is trusted,
only within 10 % of its period) and refined by a parabola through the best grid point and
its neighbours; P is then refined by the parabola through the
Fourier fit's residuals at P and P +- ``refine_s``: a period 0.1 % off slips the phase by 8 mm
over three laps of the ellipse. A refit runs every ``refit_every_s``, one stage per fix.

Model. Each horizontal axis over the last ``fit_laps`` laps is a Fourier series in time with
frequency W = 2 pi / P, fitted by least squares to the fixes' positions and velocities together,

    p(t) = c_0 + sum_{k=1..H} a_k cos(k W t) + b_k sin(k W t),   v(t) = p'(t),

each row weighted by its fix noise: min sum |p_i - p(t_i)|^2 + (sigma_h / sigma_v)^2
|v_i - v(t_i)|^2 (weighting velocities by 0.1 s instead of sigma_h / sigma_v = 1 s left 0.9-1.4
cm of horizontal estimate error on the ellipse at 10 Hz, against 0.7-1.2),

with a small ridge weight growing with k^4 (acceleration amplifies harmonic k by (k W)^2).
Position, velocity and acceleration over the horizon are the series and its derivatives. The
vertical stays with the local predictor: a first harmonic fitted to 4 cm vertical noise over
three laps has about 1 cm of amplitude by itself, against 0.3 cm from the filter's slow
vertical model.

Trust. The model is used only while the fit's horizontal position residual (rms) is below
``max_residual_ratio`` times the fixes' own noise, sqrt(2) sigma_h, and the newest
fix lies horizontally within max(``gate_m``, 5 sigma_h) of the model; a fix outside the gate
(the deck left its route) drops the model at once, and the local predictor carries on until a
new fit passes, which also needs the newest ``match_window_s`` of fixes inside the gate and
the deck moving (mean speed over them >= ``min_speed_mps``).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from flightctl.estimation.turn import TurnPredictor

VELOCITY_WEIGHT_S = 0.1       # the period search's velocity weight tau [s]
# While a model is trusted the period search looks within this fraction of its period: the
# whole 1-20 s grid (1900 lags) was the refit's costliest stage, 0.9 ms of a control tick.
KNOWN_PERIOD_SPAN = 0.1
_DONE = object()


@dataclass(frozen=True)
class RouteConfig:
    min_period_s: float = 1.0
    max_period_s: float = 20.0
    history_s: float = 40.0
    # At most one fix per this interval joins the history, so a 100 Hz beacon costs the
    # refit (inside the control tick) no more than a 20 Hz one.
    history_dt_s: float = 0.05
    laps_needed: float = 2.0       # history must cover this many periods before a fit
    fit_laps: float = 3.0          # the fit uses at most this many of the newest laps
    harmonics: int = 8             # ellipse, 2 cm fixes: 8 fits acc to 0.8 m/s^2, 14 to 1.5
    ridge: float = 1e-6
    match_window_s: float = 1.0
    lag_step_s: float = 0.01
    refine_s: float = 0.02
    refit_every_s: float = 0.5
    max_residual_ratio: float = 1.5  # fit rms over the fixes' noise above this: no route
    min_residual_m: float = 0.01     # floor of the allowed fit rms (clean fixes)
    gate_m: float = 0.10             # newest fix this far from the model: the route changed
    # A deck standing (nearly) still matches itself at every lag; the local model knows it
    # better (the car track's stops: 5 cm vs 1.5 cm at 0.3 s ahead with the route model on).
    min_speed_mps: float = 0.2

    def __post_init__(self) -> None:
        if not 0 < self.min_period_s < self.max_period_s:
            raise ValueError("RouteConfig: need 0 < min_period_s < max_period_s, got "
                             f"{self.min_period_s}, {self.max_period_s}")
        if self.harmonics < 1 or self.laps_needed < 1.0 or self.fit_laps < self.laps_needed:
            raise ValueError("RouteConfig: need harmonics >= 1 and 1 <= laps_needed <= "
                             f"fit_laps, got {self.harmonics}, {self.laps_needed}, "
                             f"{self.fit_laps}")


@dataclass(frozen=True)
class RouteModel:
    """A fitted lap: Fourier coefficients per horizontal axis (2, 2H + 1) at ``omega``."""

    period_s: float
    coeffs: np.ndarray
    residual_m: float
    fitted_at_s: float

    @property
    def omega(self) -> float:
        return 2.0 * math.pi / self.period_s

    def evaluate(self, t: np.ndarray, derivative: int) -> np.ndarray:
        """Horizontal position (0), velocity (1) or acceleration (2) at times ``t``, shape
        (len(t), 2)."""
        return self.evaluate_all(t, derivative + 1)[derivative]

    def evaluate_all(self, t: np.ndarray, count: int = 3) -> list[np.ndarray]:
        """Position, velocity and acceleration (the first ``count``) at times ``t``, each
        (len(t), 2), from one set of cos(k W t), sin(k W t)."""
        h = (self.coeffs.shape[1] - 1) // 2
        return [b @ self.coeffs.T for b in _bases(np.asarray(t, float), self.omega, h, count)]


def _bases(t: np.ndarray, omega: float, harmonics: int, count: int) -> list[np.ndarray]:
    """The rows [1, cos(k W t).., sin(k W t)..] and their first ``count`` - 1 derivatives in
    t, k = 1..harmonics: d/dt [cos, sin](k W t) = k W [-sin, cos], and again -(k W)^2 [cos,
    sin]."""
    kw = omega * np.arange(1, harmonics + 1)
    ang = np.outer(t, kw)
    c, s = np.cos(ang), np.sin(ang)
    ones, zeros = np.ones((len(t), 1)), np.zeros((len(t), 1))
    rows = [np.hstack([ones, c, s]), np.hstack([zeros, -s * kw, c * kw]),
            np.hstack([zeros, -c * kw ** 2, -s * kw ** 2])]
    return rows[:count]


class RoutePredictor:
    """The periodic route model in front of ``base`` (same update/predict interface)."""

    def __init__(self, base: TurnPredictor, cfg: RouteConfig = RouteConfig()) -> None:
        self.base = base
        self.cfg = cfg
        sh = base.cfg.pos_sigma_m
        self.max_residual_m = max(cfg.min_residual_m,
                                  cfg.max_residual_ratio * math.sqrt(2.0) * sh)
        self.gate_m = max(cfg.gate_m, 5.0 * sh)
        self.velocity_weight_s = sh / base.cfg.vel_sigma_mps
        self._t: list[float] = []
        self._p: list[np.ndarray] = []
        self._v: list[np.ndarray] = []
        self.model: RouteModel | None = None
        self._last_fit_s = -math.inf
        self._refit: Iterator[None] | None = None   # the refit in progress, a stage per fix
        self.fits = 0
        self.dropped = 0            # models dropped because a fix left the gate
        self.failed_refits = 0      # refits abandoned on a singular fit

    # the interface the loops use ------------------------------------------------------------
    @property
    def t_fix(self) -> float | None:
        return self.base.t_fix

    @property
    def accepted(self) -> int:
        return self.base.accepted

    @property
    def rejected(self) -> int:
        return self.base.rejected

    def update(self, t_s: float, pos: np.ndarray, vel: np.ndarray,
               pos_sigma_m: float | None = None) -> bool:
        """Fuse a fix into the local predictor (``pos_sigma_m`` as its own); an accepted fix
        is checked against the route model, joins the history (at most one per
        ``history_dt_s``), may start a refit, and advances the refit in progress by one
        stage."""
        if not self.base.update(t_s, pos, vel, pos_sigma_m):
            return False
        pos, vel = np.asarray(pos, float), np.asarray(vel, float)
        if self.model is not None:
            off = float(np.linalg.norm(pos[:2] - self.model.evaluate(np.array([t_s]), 0)[0]))
            if off > self.gate_m:
                self.model = None
                self.dropped += 1
        if not self._t or t_s - self._t[-1] >= self.cfg.history_dt_s - 1e-9:
            self._t.append(t_s)
            self._p.append(pos)
            self._v.append(vel)
            while self._t[0] < t_s - self.cfg.history_s:
                del self._t[0], self._p[0], self._v[0]
            if self._refit is None and t_s - self._last_fit_s >= self.cfg.refit_every_s:
                self._last_fit_s = t_s
                self._refit = self._refit_stages()
        if self._refit is not None:
            try:
                if next(self._refit, _DONE) is _DONE:
                    self._refit = None
            except np.linalg.LinAlgError:
                # A degenerate fit (singular normal equations): this refit is dropped, the
                # model in use stays, and the next refit starts on schedule.
                self._refit = None
                self.failed_refits += 1
        return True

    def preview_start(self, t0_s: float, ts: float) -> float:
        """The time row 0 of ``predict(t0_s, _, ts)`` stands for."""
        if self.model is None or self.base.t_fix is None:
            return self.base.preview_start(t0_s, ts)
        return t0_s

    def predict(self, t0_s: float, steps: int, ts: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration at t0 + k ts, k = 0..steps (each (steps+1, 3)):
        horizontally from the route model while it is trusted, else (and vertically) from the
        local predictor."""
        if self.model is None or self.base.t_fix is None:
            return self.base.predict(t0_s, steps, ts)
        t = t0_s + ts * np.arange(steps + 1)
        n = steps + 1
        pos, vel = np.empty((n, 3)), np.empty((n, 3))
        acc = np.zeros((n, 3))
        pos[:, :2], vel[:, :2], acc[:, :2] = self.model.evaluate_all(t)
        pos[:, 2], vel[:, 2] = self.base.height(t)
        return pos, vel, acc

    # learning the route -----------------------------------------------------------------------
    def _refit_stages(self) -> Iterator[None]:
        """One refit, a stage per fix: the period search, the fit at P, the fits at P -+ d,
        the fit at the refined period, then the verdict. Each stage is 0.2-0.5 ms, so no
        control tick carries the whole refit (1.4 ms p50; with it in one tick the SITL loop
        overran its 10 ms six times in ten flights)."""
        cfg = self.cfg
        t = np.asarray(self._t)
        span = t[-1] - t[0] if t.size else 0.0
        if span < cfg.laps_needed * cfg.min_period_s:
            return
        p, v = np.asarray(self._p), np.asarray(self._v)
        recent = t >= t[-1] - cfg.match_window_s
        if float(np.mean(np.linalg.norm(v[recent, :2], axis=1))) < cfg.min_speed_mps:
            self.model = None
            return
        known = None if self.model is None else self.model.period_s
        period = self._period(t, p, v, min(cfg.max_period_s, span / cfg.laps_needed), known)
        if period is None:
            return
        yield
        model = self._fit(t, p, v, period)
        if cfg.refine_s > 0:
            # The period at the minimum of the parabola through the fit residuals at P - d,
            # P, P + d, kept only if its fit is better.
            d = cfg.refine_s
            yield
            lo = self._fit(t, p, v, period - d).residual_m
            yield
            hi = self._fit(t, p, v, period + d).residual_m
            curv = lo - 2.0 * model.residual_m + hi
            if curv > 0:
                yield
                shift = max(-1.0, min(1.0, 0.5 * (lo - hi) / curv)) * d
                better = self._fit(t, p, v, period + shift)
                model = better if better.residual_m < model.residual_m else model
        # The verdict on the fixes as they are now (the refit took a few fixes).
        tn = np.asarray(self._t)
        now = tn >= tn[-1] - cfg.match_window_s
        off = np.linalg.norm(np.asarray(self._p)[now, :2] - model.evaluate(tn[now], 0), axis=1)
        if model.residual_m <= self.max_residual_m and float(off.max()) <= self.gate_m:
            self.model = model
            self.fits += 1
        elif self.model is not None and tn[-1] - self.model.fitted_at_s > cfg.history_s / 4:
            self.model = None  # fits keep failing: the route is not repeating any more

    def _period(self, t: np.ndarray, p: np.ndarray, v: np.ndarray, max_lag: float,
                known_s: float | None = None) -> float | None:
        """argmin over lags of J(L) (module docstring), or None without a clear minimum; with
        the trusted model's period ``known_s`` only lags within ``KNOWN_PERIOD_SPAN`` of it
        (a deck that changed its route leaves the gate and drops the model first)."""
        cfg = self.cfg
        if max_lag <= cfg.min_period_s:
            return None
        recent = t >= t[-1] - cfg.match_window_s
        tr = t[recent]
        low, high = cfg.min_period_s, max_lag
        if known_s is not None:
            low = max(low, (1.0 - KNOWN_PERIOD_SPAN) * known_s)
            high = min(high, (1.0 + KNOWN_PERIOD_SPAN) * known_s)
        lags = np.arange(low, high, cfg.lag_step_s)
        lags = lags[tr[0] - lags >= t[0]]  # the shifted window must lie inside the history
        if lags.size < 3:
            return None
        shifted = tr[None, :] - lags[:, None]          # (lags, window)
        cost = np.zeros(lags.size)
        for axis in range(2):
            dp = p[recent, axis][None, :] - np.interp(shifted, t, p[:, axis])
            dv = v[recent, axis][None, :] - np.interp(shifted, t, v[:, axis])
            cost += np.mean(dp ** 2 + (VELOCITY_WEIGHT_S ** 2) * dv ** 2, axis=1)
        # Two laps match as well as one: take the shortest lag whose local minimum is within
        # twice the best (the noise floor), not the global minimum.
        interior = np.flatnonzero((cost[1:-1] <= cost[:-2]) & (cost[1:-1] <= cost[2:])) + 1
        good = interior[cost[interior] <= 2.0 * cost.min()]
        if good.size == 0:
            return None
        i = int(good[0])
        c0, c1, c2 = cost[i - 1], cost[i], cost[i + 1]
        curv = c0 - 2.0 * c1 + c2
        shift = 0.5 * (c0 - c2) / curv if curv > 0 else 0.0
        return float(lags[i] + shift * cfg.lag_step_s)

    def _fit(self, t: np.ndarray, p: np.ndarray, v: np.ndarray, period: float) -> RouteModel:
        """Least-squares Fourier fit of positions and velocities (module docstring)."""
        cfg = self.cfg
        use = t >= t[-1] - cfg.fit_laps * period
        tu, pu, vu = t[use], p[use], v[use]
        omega = 2.0 * math.pi / period
        h = cfg.harmonics
        wv = self.velocity_weight_s
        at_p, at_v = _bases(tu, omega, h, 2)
        a = np.vstack([at_p, wv * at_v])
        k = np.arange(1, h + 1, dtype=float)
        penalty = np.sqrt(cfg.ridge * len(tu)) * np.r_[0.0, k ** 2, k ** 2]
        rhs = np.vstack([pu[:, :2], wv * vu[:, :2]])
        # The normal equations (A'A + D^2) c = A' rhs: the basis over a few laps is well
        # conditioned (cond(A) about 10), and they cost a quarter of an SVD least squares.
        coeffs = np.linalg.solve(a.T @ a + np.diag(penalty ** 2), a.T @ rhs).T
        resid = pu[:, :2] - at_p @ coeffs.T
        rms = float(np.sqrt(np.mean(np.sum(resid ** 2, axis=1))))
        return RouteModel(period, coeffs, rms, float(t[-1]))
