"""The two-mode IMM turn filter against the single turn UKF on a realistic beacon (10 Hz,
2 cm, 5 cm/s, 80 ms late: a u-blox RTK receiver through an autopilot), and the rule that
picks the platform estimator for a feed."""

from __future__ import annotations

import numpy as np
import pytest

from flightctl.estimation.imm import ImmTurnPredictor
from flightctl.estimation.route import RoutePredictor
from flightctl.estimation.turn import TurnFilterConfig, TurnPredictor
from flightctl.flightconfig import FlightConfig, PlatformModel, platform_model_for
from flightctl.stages.deck import make_predictor
from sim.beacon import BeaconConfig, DelayedFixFeed
from sim.paths import make_path
from sim.platform import DeckGeometry, MovingPlatform

RTK = {"sigma_h_m": 0.02, "sigma_v_m": 0.04, "sigma_vel_mps": 0.05, "latency_s": 0.08}


def _fly_beacon(scenario: str, predictor: TurnPredictor, seed: int, seconds: float = 16.0,
                ahead_s: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal position and velocity errors [m, m/s] of the deck predicted ``ahead_s``
    past each 10 ms tick from 4 s on (the deck starts at 2 s), fixes fused as they arrive."""
    deck = MovingPlatform(make_path(scenario, None, 1.0), DeckGeometry(), start_s=2.0)
    feed = DelayedFixFeed(BeaconConfig(rate_hz=10.0, seed=seed, **RTK), deck.motion)
    seq, pos_err, vel_err = -1, [], []
    for k in range(round(seconds / 0.01)):
        t = k * 0.01
        feed.advance(t)
        fix = feed.latest()
        if fix is not None and fix.seq != seq:
            seq = fix.seq
            predictor.update(fix.t_s, np.asarray(fix.pos), np.asarray(fix.vel))
        if fix is None or t < 4.0:
            continue
        pp, pv, _ = predictor.predict(t + ahead_s, 0, 0.01)
        true_p, true_v = deck.motion(t + ahead_s)
        pos_err.append(np.hypot(*(pp[0, :2] - true_p[:2])))
        vel_err.append(np.hypot(*(pv[0, :2] - true_v[:2])))
    return np.asarray(pos_err), np.asarray(vel_err)


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a * a)))


def _filters() -> tuple[TurnPredictor, ImmTurnPredictor]:
    cfg = TurnFilterConfig(pos_sigma_m=0.02, vel_sigma_mps=0.05, vertical_sigma_m=0.04)
    return TurnPredictor(cfg), ImmTurnPredictor(cfg)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_straight_deck_is_averaged_far_harder_than_by_the_single_filter(seed: int) -> None:
    single, imm = _filters()
    _, v_single = _fly_beacon("line", single, seed)
    p_imm, v_imm = _fly_beacon("line", imm, seed)
    # The single agile filter passes the velocity noise through (about 17 cm/s rms here).
    assert _rms(v_imm) < 0.6 * _rms(v_single)
    assert _rms(v_imm) < 0.10 and _rms(p_imm) < 0.03
    assert imm.steady_probability > 0.8


def test_the_agile_mode_takes_the_ellipse_ends() -> None:
    """Through the ellipse's 8 rad/s ends the steady mode loses; over a lap the mode
    probability swings, and the IMM with the route model in front still lands its preview
    within a few cm."""
    _, imm = _filters()
    deck = MovingPlatform(make_path("ellipse", None, 1.0), DeckGeometry(), start_s=2.0)
    feed = DelayedFixFeed(BeaconConfig(rate_hz=10.0, seed=4, **RTK), deck.motion)
    steady = []
    for k in range(800):
        feed.advance(k * 0.01)
        fix = feed.latest()
        if fix is not None and (not steady or fix.seq != steady[-1][0]):
            imm.update(fix.t_s, np.asarray(fix.pos), np.asarray(fix.vel))
            steady.append((fix.seq, imm.steady_probability))
    late = np.array([p for _, p in steady[40:]])
    assert late.min() < 0.2 and late.max() > 0.5
    route = RoutePredictor(_filters()[1])
    p_err, _ = _fly_beacon("ellipse", route, seed=4, seconds=20.0)
    assert _rms(p_err[-600:]) < 0.05   # the learnt route, laps 4-6


def test_a_restart_resets_both_modes_to_the_fix() -> None:
    _, imm = _filters()
    imm.update(0.0, np.array([1.0, 2.0, 0.1]), np.array([0.5, 0.0, 0.0]))
    imm.update(0.1, np.array([1.05, 2.0, 0.1]), np.array([0.5, 0.0, 0.0]))
    imm._reset(0.2, np.array([5.0, 5.0, 0.1, 0.0, 1.0, 0.0]))
    for f in (imm.agile, imm.steady, imm.ukf):
        np.testing.assert_allclose(f.x[:4], [5.0, 5.0, 0.0, 1.0])
    assert imm.steady_probability == pytest.approx(0.5)


def test_exact_fixes_every_tick_get_the_jerk_filter_anything_noisy_the_configured() -> None:
    route, turn, jerk = PlatformModel.ROUTE, PlatformModel.TURN, PlatformModel.JERK
    assert platform_model_for(route, 100.0, 100.0, 0.0) == jerk
    assert platform_model_for(route, 100.0, 100.0, 0.02) == route
    assert platform_model_for(jerk, 100.0, 100.0, 0.02) == route
    assert platform_model_for(turn, 10.0, 100.0, 0.0) == turn
    assert platform_model_for(jerk, 10.0, 100.0, 0.0) == route


def test_the_default_estimator_is_the_route_model_over_the_imm() -> None:
    p = make_predictor(FlightConfig(), 0.01)
    assert isinstance(p, RoutePredictor) and isinstance(p.base, ImmTurnPredictor)
    imm = make_predictor(FlightConfig().with_(platform_model=PlatformModel.IMM), 0.01)
    assert isinstance(imm, ImmTurnPredictor)
    single = make_predictor(FlightConfig().with_(platform_model=PlatformModel.TURN), 0.01)
    assert type(single) is TurnPredictor
