"""The periodic route predictor: learns a repeating route from beacon fixes, predicts the deck
from it, and falls back to the turn UKF when the deck does not repeat or leaves the route."""

import math

import numpy as np
import pytest

from flightctl.estimation.route import RouteConfig, RoutePredictor
from flightctl.estimation.turn import TurnFilterConfig, TurnPredictor
from sim.beacon import BeaconConfig, DelayedFixFeed
from sim.paths import LinePath, make_path

BEACON = BeaconConfig(seed=7)  # 10 Hz, 2 cm horizontal, 4 cm vertical, 2 cm/s, 50 ms


def _turn() -> TurnPredictor:
    return TurnPredictor(TurnFilterConfig(pos_sigma_m=BEACON.sigma_h_m,
                                          vel_sigma_mps=BEACON.sigma_vel_mps,
                                          vertical_sigma_m=BEACON.sigma_v_m,
                                          turn_prior_tau_s=0.1))


def _fixes(path, until_s):
    feed = DelayedFixFeed(BEACON, lambda t: (path.sample(t).pos, path.sample(t).vel))
    feed.advance(until_s)
    return feed.delivered


def _fly_preview(path, preds, t_end, t_from):
    """Ticks at 100 Hz as the lock-step loop does (fixes arrive late, 10 Hz); from ``t_from``
    on, each predictor's preview acceleration (k = 0..10) against the truth: rms per name."""
    feed = DelayedFixFeed(BEACON, lambda t: (path.sample(t).pos, path.sample(t).vel))
    seq = -1
    err: dict[str, list[float]] = {name: [] for name in preds}
    for t in np.arange(0.0, t_end, 0.01):
        feed.advance(t)
        fix = feed.latest()
        if fix is not None and fix.seq != seq:
            seq = fix.seq
            for p in preds.values():
                p.update(fix.t_s, np.asarray(fix.pos), np.asarray(fix.vel))
        if t < t_from:
            continue
        truth = np.array([path.sample(t + 0.01 * k).acc for k in range(11)])
        for name, p in preds.items():
            _, _, acc = p.predict(t, 10, 0.01)
            err[name].extend(np.sum((acc[:, :2] - truth[:, :2]) ** 2, axis=1))
    return {name: float(np.sqrt(np.mean(e))) for name, e in err.items()}


def test_learns_the_ellipse_and_predicts_its_turns_far_better_than_the_turn_model():
    path = make_path("ellipse", None, 1.0)
    route, turn = RoutePredictor(_turn()), _turn()
    rms = _fly_preview(path, {"route": route, "turn": turn}, 10.5, 8.0)
    assert route.model is not None and route.fits > 0 and route.dropped == 0
    assert route.model.period_s == pytest.approx(path.length / 1.0, rel=2e-3)
    # Measured (beacon seed 7, 8-10.5 s): route about 1.2 m/s^2 rms, turn UKF about 2.5.
    assert rms["route"] < 0.6 * rms["turn"], rms
    t = np.linspace(9.0, 9.3, 31)          # the preview's one-pass series is the series
    for derivative, value in enumerate(route.model.evaluate_all(t)):
        np.testing.assert_allclose(value, route.model.evaluate(t, derivative), atol=1e-9)


def test_a_singular_fit_drops_that_refit_and_keeps_the_model(monkeypatch):
    path = make_path("ellipse", None, 1.0)
    route = RoutePredictor(_turn())
    for fix in _fixes(path, 8.0):
        route.update(fix.t_s, np.asarray(fix.pos), np.asarray(fix.vel))
    model = route.model
    assert model is not None

    def singular(*args, **kwargs):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(np.linalg, "solve", singular)
    feed = DelayedFixFeed(BEACON, lambda t: (path.sample(t).pos, path.sample(t).vel))
    feed.advance(10.0)
    for fix in feed.delivered:
        if fix.t_s > route.t_fix:
            assert route.update(fix.t_s, np.asarray(fix.pos), np.asarray(fix.vel))
    assert route.failed_refits >= 2 and route.model is model   # still predicting from it
    pos, _, _ = route.predict(route.t_fix, 10, 0.01)
    assert np.isfinite(pos).all()


def test_a_straight_line_has_no_period_and_the_turn_model_predicts():
    path = LinePath(1.0)
    route, turn = RoutePredictor(_turn()), _turn()
    for m in _fixes(path, 8.0):
        route.update(m.t_s, m.pos, m.vel)
        turn.update(m.t_s, m.pos, m.vel)
    assert route.model is None
    a, b = route.predict(8.0, 10, 0.01), turn.predict(8.0, 10, 0.01)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y)


def test_leaving_the_route_drops_the_model_and_the_turn_model_takes_over():
    path = make_path("ellipse", None, 1.0)
    route = RoutePredictor(_turn())
    fixes = _fixes(path, 8.0)
    for m in fixes:
        route.update(m.t_s, m.pos, m.vel)
    assert route.model is not None
    # The deck stops turning and carries straight on at its last velocity (fixes at 10 Hz):
    # the first fix more than 10 cm off the route drops the model.
    last = fixes[-1]
    p0, v0 = np.asarray(last.pos), np.asarray(last.vel)
    dropped_at = None
    for k in range(1, 11):
        t = last.t_s + 0.1 * k
        route.update(t, p0 + v0 * 0.1 * k, v0)
        if route.model is None:
            dropped_at = t - last.t_s
            break
    assert dropped_at is not None and dropped_at <= 0.5 and route.dropped >= 1
    for k in range(1, 11):  # a second more off the route: no fit is trusted again
        t = last.t_s + dropped_at + 0.1 * k
        route.update(t, p0 + v0 * (t - last.t_s), v0)
        assert route.model is None
    a, b = route.predict(t, 5, 0.01), route.base.predict(t, 5, 0.01)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y)


def test_rejected_fixes_are_not_learned():
    route = RoutePredictor(_turn())
    assert route.update(0.0, np.zeros(3), np.array([1.0, 0.0, 0.0]))
    assert not route.update(0.1, np.array([math.nan, 0.0, 0.0]), np.zeros(3))
    assert not route.update(0.05, np.zeros(3), np.zeros(3))  # out of order
    assert len(route._t) == 1 and route.rejected == 2


@pytest.mark.parametrize("kw", [dict(min_period_s=5.0, max_period_s=2.0),
                                dict(harmonics=0), dict(laps_needed=3.0, fit_laps=2.0)])
def test_inconsistent_config_is_refused(kw):
    with pytest.raises(ValueError, match="RouteConfig"):
        RouteConfig(**kw)


def test_a_deck_standing_still_is_left_to_the_turn_model():
    """A still deck matches itself at every lag; on the car track's stops the route model
    predicted 5 cm worse than the UKF at 0.3 s, so it must not engage."""
    path = LinePath(0.0)
    route = RoutePredictor(_turn())
    for m in _fixes(path, 8.0):
        route.update(m.t_s, m.pos, m.vel)
    assert route.model is None and route.fits == 0


def test_a_100hz_beacon_is_thinned_to_20hz_in_the_history_and_still_learned():
    """The refit runs inside the control tick: its work must not grow with the beacon rate."""
    import dataclasses

    path = make_path("ellipse", None, 1.0)
    fast = dataclasses.replace(BEACON, rate_hz=100.0)
    feed = DelayedFixFeed(fast, lambda t: (path.sample(t).pos, path.sample(t).vel))
    feed.advance(8.0)
    route = RoutePredictor(_turn())
    for m in feed.delivered:
        route.update(m.t_s, m.pos, m.vel)
    assert len(feed.delivered) > 700
    assert len(route._t) <= 8.0 / 0.05 + 1 and np.min(np.diff(route._t)) >= 0.05 - 1e-9
    assert route.model is not None
    assert route.model.period_s == pytest.approx(path.length, rel=2e-3)
