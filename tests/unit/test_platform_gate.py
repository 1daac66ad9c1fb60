"""The platform filters' glitch gate: one bad fix is dropped, a lasting jump is followed."""

from __future__ import annotations

import numpy as np
import pytest

from flightctl.estimation.cv import ConstantVelocityPredictor
from flightctl.estimation.gate import MAX_GATED_IN_ROW
from flightctl.estimation.platform import JerkPredictor
from flightctl.estimation.turn import TurnFilterConfig, TurnPredictor

FILTERS = {
    "turn": lambda: TurnPredictor(TurnFilterConfig()),
    "cv": lambda: ConstantVelocityPredictor(),
    "jerk": lambda: JerkPredictor(0.01, 0.02, 0.02),
}


def _fixes(est, t0: float, t1: float, hz: float, offset: float = 0.0) -> list[bool]:
    out = []
    for t in np.arange(t0, t1, 1.0 / hz):
        out.append(est.update(float(t), np.array([t + offset, 0.0, 0.0]),
                              np.array([1.0, 0.0, 0.0])))
    return out


@pytest.mark.parametrize("name", FILTERS)
def test_one_5m_glitch_is_dropped_and_the_estimate_does_not_move(name):
    est = FILTERS[name]()
    hz = 100.0 if name == "jerk" else 10.0
    assert all(_fixes(est, 0.0, 3.0, hz))
    t = 3.0
    assert not est.update(t, np.array([t + 5.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    assert all(_fixes(est, t + 1 / hz, t + 1.0, hz))
    pos, _, _ = est.predict(4.0, 0, 0.01)
    assert pos[0, 0] == pytest.approx(4.0, abs=0.05)
    assert est.rejected == 1


@pytest.mark.parametrize("name", FILTERS)
def test_a_lasting_jump_is_followed_after_the_run_limit(name):
    est = FILTERS[name]()
    hz = 100.0 if name == "jerk" else 10.0
    _fixes(est, 0.0, 3.0, hz)
    accepted = _fixes(est, 3.0, 3.0 + 20 / hz, hz, offset=5.0)
    assert accepted[:MAX_GATED_IN_ROW] == [False] * MAX_GATED_IN_ROW
    assert accepted[MAX_GATED_IN_ROW]
    pos, _, _ = est.predict(3.0 + 20 / hz, 0, 0.01)
    assert pos[0, 0] == pytest.approx(3.0 + 20 / hz + 5.0, abs=0.5)


def test_turn_rate_prior_halves_the_preview_acceleration_error_on_the_ellipse():
    """10 Hz fixes (2 cm, 2 cm/s, 50 ms late) of the paper's ellipse (1 to 8 rad/s): the
    acceleration the preview feeds forward, 0..0.1 s past now, against the truth."""
    import numpy as np

    from flightctl.estimation.turn import TurnFilterConfig, TurnPredictor
    from sim.beacon import BeaconConfig, DelayedFixFeed
    from sim.paths import make_path

    path = make_path("ellipse", None, 1.0)

    def acc_rms(tau):
        feed = DelayedFixFeed(BeaconConfig(seed=7), lambda t: (path.sample(t).pos,
                                                               path.sample(t).vel))
        est, seq, err = TurnPredictor(TurnFilterConfig(turn_prior_tau_s=tau)), -1, []
        for k in range(800):
            t = k * 0.01
            feed.advance(t)
            f = feed.latest()
            if f is not None and f.seq != seq:
                seq = f.seq
                est.update(f.t_s, np.asarray(f.pos), np.asarray(f.vel))
            if t >= 3.0:
                _, _, pa = est.predict(t, 10, 0.01)
                truth = np.array([path.sample(t + i * 0.01).acc for i in range(11)])
                err.append(np.linalg.norm(pa[:, :2] - truth[:, :2], axis=1))
        return float(np.sqrt(np.mean(np.square(err))))

    without, with_prior = acc_rms(None), acc_rms(0.1)
    assert without > 3.0            # about 4.3 m/s^2: no better than predicting zero
    assert with_prior < 0.65 * without
