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
