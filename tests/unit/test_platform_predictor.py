"""The per-tick platform predictor's turn-rate fit (w, w', w'') on clean fixes."""

import numpy as np
import pytest

from flightctl.estimation.platform import PlatformPredictor
from sim.paths import make_path

TS = 0.01


def _turn_rate(path, t):
    s = path.sample(t)
    v, a = s.vel, s.acc
    return (v[0] * a[1] - v[1] * a[0]) / (v[0] ** 2 + v[1] ** 2)


def _fed(path, until_s, **kw):
    pred = PlatformPredictor(TS, 0.0, 0.0, **kw)
    for k in range(round(until_s / TS) + 1):
        s = path.sample(k * TS)
        pred.update(s.pos, s.vel)
    return pred


def test_the_fit_finds_the_ellipse_turn_rate_and_its_derivatives():
    path = make_path("ellipse", None, 1.0)
    t = 2.0
    pred = _fed(path, t)
    fitted = pred.turn_rate_derivatives()
    assert fitted is not None
    h = 1e-3
    w = [_turn_rate(path, t + d) for d in (-h, 0.0, h)]
    truth = (w[1], (w[2] - w[0]) / (2 * h), (w[2] - 2 * w[1] + w[0]) / h ** 2)
    assert fitted[0] == pytest.approx(truth[0], abs=0.05)
    assert fitted[1] == pytest.approx(truth[1], abs=1.0)
    assert fitted[2] == pytest.approx(truth[2], abs=0.1 * abs(truth[2]) + 20.0)


def test_w_ddot_halves_the_preview_acceleration_error_where_the_curvature_peaks():
    """Over a whole lap, 50 ms ahead (where the feedforward and the first moves act): the
    preview's acceleration error with the fit against the same filter without it (w'' = 0,
    w' from the jerk). Measured: worst 0.88 vs 1.76 m/s^2, rms 0.19 vs 0.41. At 0.1 s both
    are poor (worst 4.8 vs 5.3): no local model sees a curvature peak that far ahead."""
    path = make_path("ellipse", None, 1.0)
    with_fit = PlatformPredictor(TS, 0.0, 0.0)
    without = PlatformPredictor(TS, 0.0, 0.0, turn_rate_window=0)
    errors: dict[str, list[float]] = {"with": [], "without": []}
    for k in range(round(3.5 / TS)):
        s = path.sample(k * TS)
        for name, pred in (("with", with_fit), ("without", without)):
            pred.update(s.pos, s.vel)
            if k * TS < 1.0:
                continue
            _, _, acc = pred.predict(10)
            errors[name].append(float(np.linalg.norm(acc[5] - path.sample((k + 5) * TS).acc)))
    worst = {name: max(e) for name, e in errors.items()}
    rms = {name: float(np.sqrt(np.mean(np.square(e)))) for name, e in errors.items()}
    assert worst["with"] < 0.6 * worst["without"], worst
    assert rms["with"] < 0.6 * rms["without"], rms


def test_noisy_fixes_leave_the_fit_off_and_a_short_window_is_refused():
    assert PlatformPredictor(TS, 0.05, 0.01).turn_rate_derivatives() is None
    with pytest.raises(ValueError, match="turn_rate_window"):
        PlatformPredictor(TS, 0.0, 0.0, turn_rate_window=3)


def test_a_gap_between_fixes_starts_the_window_over():
    path = make_path("ellipse", None, 1.0)
    pred = _fed(path, 1.0)
    assert pred.turn_rate_derivatives() is not None
    s = path.sample(1.05)
    pred.update(s.pos, s.vel, dt=0.05)
    assert pred.turn_rate_derivatives() is None


@pytest.mark.parametrize("scenario, sigma", [("ellipse", 0.0), ("ellipse", 0.005),
                                             ("line", 0.005)])
def test_the_peak_deck_acceleration_matches_the_predicted_accelerations(scenario, sigma):
    # The closed form |a_xy| = sqrt(a_t^2 + (V w)^2) against the full prediction's a, over
    # the touchdown window the flight loop checks (k = 0..9 at 50 ms), behind the newest fix.
    from flightctl.estimation.platform import JerkPredictor, peak_horizontal_acc

    path = make_path(scenario, None, 1.0)
    pred = JerkPredictor(TS, sigma, sigma)
    rng = np.random.default_rng(2)
    checked = 0
    for k in range(300):
        s = path.sample(k * TS)
        pred.update(k * TS, s.pos + rng.normal(0.0, sigma, 3), s.vel + rng.normal(0.0, sigma, 3))
        if k % 10 == 0:
            t0 = k * TS + 0.03
            _, _, acc = pred.predict(t0, 9, 0.05)
            full = float(np.max(np.hypot(acc[:, 0], acc[:, 1])))
            assert peak_horizontal_acc(pred, t0, 9, 0.05) == pytest.approx(full, rel=1e-9,
                                                                             abs=1e-12)
            checked += full > 0.5
    assert checked > 0 or scenario == "line"   # the ellipse's turns were in the windows
