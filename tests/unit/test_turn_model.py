"""The turn UKF's array forms against their step-by-step and filterpy originals: the motion
integrated over all sigma points and horizon steps at once, the sigma points and cross
variance built as arrays, and the vertical filter's written-out Gaussian likelihood."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

from flightctl.estimation import turn
from flightctl.estimation.turn import TurnFilterConfig, TurnPredictor, turn_propagate_rows
from flightctl.estimation.vertical import VerticalFilter


def _midpoint_steps(x: np.ndarray, dt: float, prior: tuple[float, float] | None
                    ) -> np.ndarray:
    """The oracle: the turn motion one midpoint substep at a time, in plain floats."""
    px, py, vx, vy, w, wd, at = (float(v) for v in x)
    speed = math.hypot(vx, vy)
    if speed < turn.MIN_TURN_SPEED:
        return np.array([px + vx * dt, py + vy * dt, vx, vy, w, wd, at])
    h = math.atan2(vy, vx)
    n = max(1, math.ceil(abs(dt) / turn.SUBSTEP_S))
    step = dt / n
    for _ in range(n):
        if prior is None:
            w_mid, w_next = w + 0.5 * wd * step, w + wd * step
        else:
            w0, tau = prior
            w_mid = w0 + (w - w0) * math.exp(-0.5 * step / tau)
            w_next = w0 + (w - w0) * math.exp(-step / tau)
        v_mid = max(speed + 0.5 * at * step, 0.0)
        px += v_mid * math.cos(h + 0.5 * w_mid * step) * step
        py += v_mid * math.sin(h + 0.5 * w_mid * step) * step
        h += w_mid * step
        w = w_next
        speed = max(speed + at * step, 0.0)
    return np.array([px, py, speed * math.cos(h), speed * math.sin(h), w, wd, at])


def _states(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    scale = rng.choice([0.05, 1.0, 10.0], (n, 1))          # some below the turn speed
    return np.column_stack([rng.normal(0, 1, (n, 2)), rng.normal(0, 0.1, (n, 2)) * scale,
                            rng.normal(0, 3, n), rng.normal(0, 30, n), rng.normal(0, 2, n)])


@pytest.mark.parametrize("prior", [None, (2.0, 0.3)])
@pytest.mark.parametrize("dt", [0.0, 0.01, 0.037, 0.1, 0.35])
def test_rows_move_like_one_midpoint_step_at_a_time(dt, prior):
    x = _states(400, 1)
    slow = np.hypot(x[:, 2], x[:, 3]) < turn.MIN_TURN_SPEED
    assert 0 < slow.sum() < len(x)
    expected = np.array([_midpoint_steps(row, dt, prior) for row in x])
    np.testing.assert_allclose(turn_propagate_rows(x, dt, prior), expected, rtol=0, atol=1e-12)


def _stepwise_preview(tp: TurnPredictor, t0: float, steps: int, ts: float
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The preview as a propagate per step (the oracle), horizontal position and acc."""
    prior = None if tp.cfg.turn_prior_tau_s is None else (tp.turn_mean, tp.cfg.turn_prior_tau_s)
    xk = _midpoint_steps(tp.ukf.x, t0 - tp.t_fix, prior)
    pos, acc = [], []
    for k in range(steps + 1):
        if k:
            xk = _midpoint_steps(xk, ts, prior)
        speed = math.hypot(xk[2], xk[3])
        pos.append(xk[0:2])
        if speed < turn.MIN_TURN_SPEED:
            acc.append(np.zeros(2))
        else:
            c, s = xk[2] / speed, xk[3] / speed
            acc.append([xk[6] * c - speed * xk[4] * s, xk[6] * s + speed * xk[4] * c])
    return np.array(pos), np.array(acc)


@pytest.mark.parametrize("tau", [None, 0.3])
def test_the_preview_matches_propagating_step_by_step_even_when_the_deck_stops(tau):
    tp = TurnPredictor(TurnFilterConfig(turn_prior_tau_s=tau))
    for i in range(30):                               # a 2 rad/s circle at 1 m/s
        t = 0.1 * i
        tp.update(t, np.array([math.sin(2 * t) / 2, -math.cos(2 * t) / 2, 0.0]),
                  np.array([math.cos(2 * t), math.sin(2 * t), 0.0]))
    for lead, steps, ts in ((0.0, 30, 0.01), (0.043, 30, 0.01), (0.1, 9, 0.05)):
        pos, _, acc = tp.predict(tp.t_fix + lead, steps, ts)
        want_pos, want_acc = _stepwise_preview(tp, tp.t_fix + lead, steps, ts)
        np.testing.assert_allclose(pos[:, :2], want_pos, atol=1e-12)
        np.testing.assert_allclose(acc[:, :2], want_acc, atol=1e-12)
    tp.ukf.x[6] = -8.0                                # braking hard: stopped within 0.15 s
    pos, vel, acc = tp.predict(tp.t_fix, 30, 0.01)
    want_pos, want_acc = _stepwise_preview(tp, tp.t_fix, 30, 0.01)
    assert np.all(acc[-10:] == 0.0) and np.all(np.hypot(vel[-10:, 0], vel[-10:, 1]) < 0.05)
    np.testing.assert_allclose(pos[:, :2], want_pos, atol=1e-12)
    np.testing.assert_allclose(acc[:, :2], want_acc, atol=1e-12)


def test_sigma_points_and_cross_variance_are_filterpys():
    rng = np.random.default_rng(4)
    a = rng.normal(size=(7, 7))
    x, p = rng.normal(size=7), a @ a.T + 0.1 * np.eye(7)
    ours = turn._ArraySigmaPoints(7, alpha=0.3, beta=2.0, kappa=0.0)
    theirs = MerweScaledSigmaPoints(7, alpha=0.3, beta=2.0, kappa=0.0)
    np.testing.assert_allclose(ours.sigma_points(x, p), theirs.sigma_points(x, p), atol=1e-12)
    ukf = TurnPredictor().ukf
    plain = UnscentedKalmanFilter(dim_x=7, dim_z=4, dt=0.1, fx=lambda s, dt: s,
                                  hx=lambda s: s[:4], points=theirs)
    sigmas_f, sigmas_h, z = rng.normal(size=(15, 7)), rng.normal(size=(15, 4)), rng.normal(size=4)
    np.testing.assert_allclose(ukf.cross_variance(x, z, sigmas_f, sigmas_h),
                               plain.cross_variance(x, z, sigmas_f, sigmas_h), atol=1e-12)
    with pytest.raises(np.linalg.LinAlgError):        # the filter restarts on this
        ours.sigma_points(x, -p)
    p[2, 2] = np.nan
    with pytest.raises(np.linalg.LinAlgError):        # and on this (numpy would pass NaN on)
        ours.sigma_points(x, p)


def test_a_covariance_gone_bad_restarts_the_filter_on_the_next_fix():
    tp = TurnPredictor()
    for i in range(5):
        tp.update(0.1 * i, np.array([0.1 * i, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    tp.ukf.P[3, 3] = np.nan
    assert tp.update(0.5, np.array([0.5, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    assert tp.resets == 1 and np.isfinite(tp.ukf.P).all()
    pos, vel, acc = tp.predict(0.55, 30, 0.01)
    assert np.isfinite(pos).all() and np.isfinite(vel).all() and np.isfinite(acc).all()
    assert pos[0, 0] == pytest.approx(0.55, abs=1e-6)


def test_the_vertical_models_likelihood_is_filterpys_gaussian():
    vf = VerticalFilter()
    vf.reset(np.array([0.3, 0.0]))
    vf.predict(0.1)
    vf.update(np.array([0.34, 0.05]))
    for model in (vf.level, vf.climb):
        reference = KalmanFilter(2, 2)
        reference.y, reference.S = model.y, model.S
        reference._log_likelihood = None     # filterpy's lazily computed value, not cached
        assert model.log_likelihood == pytest.approx(reference.log_likelihood, rel=1e-12)
    assert vf.level_probability < 0.5        # the climbing fix made the level model unlikely


def test_the_written_out_log_likelihood_is_filterpys():
    """The IMM weighs its modes by each UKF's fix likelihood: the closed form the filter
    computes must equal filterpy's scipy density on the same innovation."""
    from filterpy.stats import logpdf

    tp = TurnPredictor()
    for k in range(20):
        tp.update(k * 0.1, np.array([k * 0.1, 0.01 * math.sin(k), 0.1]),
                  np.array([1.0, 0.0, 0.0]))
    assert tp.ukf.log_likelihood == pytest.approx(logpdf(x=tp.ukf.y, cov=tp.ukf.S), rel=1e-12)
