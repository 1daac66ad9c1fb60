"""The deck-height IMM (level / climbing): better than one constant-velocity filter on a level
deck, and no worse where the deck climbs or heaves."""

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from flightctl.estimation.turn import TurnFilterConfig, TurnPredictor
from flightctl.estimation.vertical import VerticalConfig, VerticalFilter

RATE_HZ = 10.0
SIGMA_Z, SIGMA_VZ = 0.04, 0.02


def _fixes(seed, height, speed, seconds=10.0):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, 1.0 / RATE_HZ)
    z = np.c_[height(t) + rng.normal(0, SIGMA_Z, t.size), speed(t) + rng.normal(0, SIGMA_VZ,
                                                                             t.size)]
    return t, z


def _imm_errors(t, z, height):
    f = VerticalFilter(VerticalConfig(height_sigma_m=SIGMA_Z, speed_sigma_mps=SIGMA_VZ))
    err, levels = [], []
    for k in range(t.size):
        if k == 0:
            f.reset(z[0])
        else:
            f.predict(t[k] - t[k - 1])
            f.update(z[k])
        if t[k] >= 1.0:
            err.append(f.x[0] - height(t[k]))
            levels.append(f.level_probability)
    return np.sqrt(np.mean(np.square(err))), float(np.mean(levels))


def _single_model_errors(t, z, height, accel_sigma=0.1):
    """The constant-vertical-velocity filter the IMM replaced."""
    kf = KalmanFilter(2, 2)
    kf.H, kf.R = np.eye(2), np.diag([SIGMA_Z ** 2, SIGMA_VZ ** 2])
    kf.x, kf.P = z[0].copy(), kf.R.copy()
    err = []
    for k in range(1, t.size):
        dt = t[k] - t[k - 1]
        kf.predict(F=np.array([[1.0, dt], [0.0, 1.0]]),
                   Q=accel_sigma ** 2 * np.array([[dt ** 3 / 3, dt ** 2 / 2],
                                                  [dt ** 2 / 2, dt]]))
        kf.update(z[k])
        if t[k] >= 1.0:
            err.append(kf.x[0] - height(t[k]))
    return np.sqrt(np.mean(np.square(err)))


def level(t):
    return np.zeros_like(t)


def test_a_level_deck_is_recognised_and_its_height_averaged_better_than_one_model():
    imm, single = [], []
    for seed in range(8):
        t, z = _fixes(seed, level, level)
        rms, p_level = _imm_errors(t, z, level)
        assert p_level > 0.9
        # The best any estimator can do on a level deck: the plain average of the heights.
        average = np.cumsum(z[:, 0]) / np.arange(1, t.size + 1)
        assert rms <= 1.3 * np.sqrt(np.mean(np.square(average[t >= 1.0]))) + 1e-3
        imm.append(rms)
        single.append(_single_model_errors(t, z, level))
    assert np.mean(imm) < 0.75 * np.mean(single)


@pytest.mark.parametrize("name, height, speed", [
    ("climbing 0.3 m/s", lambda t: 0.3 * t, lambda t: np.full_like(t, 0.3)),
    ("heaving 10 cm at 0.3 Hz", lambda t: 0.1 * np.sin(2.0 * t), lambda t: 0.2 * np.cos(2.0 * t)),
])
def test_a_moving_deck_switches_to_the_climbing_model_and_keeps_its_accuracy(name, height,
                                                                           speed):
    for seed in range(3):
        t, z = _fixes(seed, height, speed)
        rms, p_level = _imm_errors(t, z, height)
        assert p_level < 0.1, name
        assert rms <= 1.05 * _single_model_errors(t, z, height) + 1e-4, name


def test_the_turn_predictor_previews_the_height_from_the_vertical_filter():
    est = TurnPredictor(TurnFilterConfig(vertical_sigma_m=SIGMA_Z))
    t, z = _fixes(0, lambda t: 0.3 * t, lambda t: np.full_like(t, 0.3))
    for k in range(t.size):
        assert est.update(t[k], np.array([0.5 * t[k], 0.0, z[k, 0]]),
                          np.array([0.5, 0.0, z[k, 1]]))
    pos, vel, _ = est.predict(t[-1], 10, 0.01)
    assert pos[-1, 2] == pytest.approx(0.3 * (t[-1] + 0.1), abs=0.02)
    assert vel[:, 2] == pytest.approx(np.full(11, 0.3), abs=0.02)
