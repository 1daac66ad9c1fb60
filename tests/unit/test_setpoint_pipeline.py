"""The latency compensation through the setpoints in flight (flightctl.estimation.pipeline)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightctl.estimation.pipeline import SetpointPipeline

MASS, G = 0.027, 9.81
TAU, DEAD = 0.135, 0.012


def _state(vx: float = 0.0, roll: float = 0.0) -> np.ndarray:
    x = np.zeros(12)
    x[2], x[3], x[6] = 0.5, vx, roll
    return x


def test_with_no_setpoint_yet_the_vehicle_coasts_level_at_hover_thrust():
    out = SetpointPipeline(TAU, DEAD, MASS, G).predict(_state(vx=1.0), 0.0, 0.08, 0.01)
    assert out[0] == pytest.approx(0.08) and out[2] == pytest.approx(0.5)
    assert out[3] == pytest.approx(1.0) and out[6] == 0.0


def test_a_roll_setpoint_acts_after_the_uplink_and_dead_time_then_follows_the_first_order():
    pipe = SetpointPipeline(TAU, DEAD, MASS, G)
    pipe.record(0.0, 0.0, 0.0, MASS * G)
    pipe.record(0.010, 0.2, 0.0, MASS * G)          # a roll step sent at 10 ms
    uplink = 0.008
    acts = 0.010 + uplink + DEAD                    # reaches the attitude loop at 30 ms
    before = pipe.predict(_state(), 0.0, acts - 0.001, uplink)
    assert before[6] == pytest.approx(0.0, abs=1e-3), "not acting before its delay"
    after = pipe.predict(_state(), 0.0, 0.130, uplink)
    expected = 0.2 * (1.0 - math.exp(-(0.130 - acts) / TAU))
    assert after[6] == pytest.approx(expected, abs=0.2 * 0.005 / TAU)   # within one step
    # Rolled right (positive roll, body FLU) the thrust pushes the vehicle towards -y.
    assert after[4] < 0.0 and after[1] < 0.0


def test_thrust_below_weight_sinks_and_a_stop_cuts_the_thrust():
    pipe = SetpointPipeline(TAU, DEAD, MASS, G)
    pipe.record(-1.0, 0.0, 0.0, 0.5 * MASS * G)   # acting all along
    half = pipe.predict(_state(), 0.0, 0.1, 0.0)
    assert half[5] == pytest.approx(-0.5 * G * 0.1, rel=1e-6)
    pipe.record(0.1, None, None, 0.0)               # a stop: attitude held, no thrust
    fall = pipe.predict(_state(roll=0.1), 0.2, 0.3, 0.0)   # acting from 0.112 s
    assert fall[5] == pytest.approx(-G * 0.1, rel=1e-6) and fall[6] == pytest.approx(0.1)


def test_old_setpoints_are_forgotten_but_the_one_acting_stays():
    pipe = SetpointPipeline(TAU, DEAD, MASS, G)
    for k in range(500):                            # 5 s of setpoints at 100 Hz
        pipe.record(k * 0.01, 0.1, 0.0, MASS * G)
    assert len(pipe._times) <= 102
    out = pipe.predict(_state(roll=0.1), 4.5, 4.6, 0.0)
    assert out[6] == pytest.approx(0.1)


def test_a_clock_that_steps_back_does_not_unsort_the_history():
    pipe = SetpointPipeline(TAU, DEAD, MASS, G)
    pipe.record(1.0, 0.1, 0.0, MASS * G)
    pipe.record(0.9, 0.2, 0.0, MASS * G)
    assert pipe._times == sorted(pipe._times)


@pytest.mark.parametrize("tau, dead", [(0.0, 0.01), (0.1, -0.01)])
def test_a_bad_loop_model_is_refused_naming_it(tau, dead):
    with pytest.raises(ValueError, match="tau"):
        SetpointPipeline(tau, dead, MASS, G)


def test_the_floor_holds_a_resting_drone_up_under_stop_setpoints():
    # Before takeoff the drone rests on the floor and the loop sends stops (no thrust): the
    # prediction 50 ms ahead must keep it there, not in a 0.5 m/s free fall through it (the
    # first MPC ticks of a SITL takeoff then asked for a 290-iteration correction).
    pipe = SetpointPipeline(TAU, DEAD, MASS, G)
    pipe.record(-1.0, None, None, 0.0)
    resting = np.zeros(12)
    resting[2] = 0.002
    out = pipe.predict(resting, 0.0, 0.05, 0.004, floor_z_m=0.0)
    assert out[2] == pytest.approx(0.0) and out[5] == 0.0
    noisy = resting.copy()
    noisy[2] = -0.001                       # a sample a mm below the floor stays put
    assert pipe.predict(noisy, 0.0, 0.05, 0.004, floor_z_m=0.0)[2] == pytest.approx(-0.001)
    high = _state()                          # 0.5 m up: a free fall, floor or not
    fall = pipe.predict(high, 0.0, 0.05, 0.004, floor_z_m=0.0)
    assert fall[5] == pytest.approx(-G * 0.05, rel=1e-6)
    assert np.array_equal(fall, pipe.predict(high, 0.0, 0.05, 0.004))
    # Thrust above weight lifts off the floor as before.
    pipe.record(0.0, 0.0, 0.0, 1.5 * MASS * G)
    lift = pipe.predict(resting, 0.0, 0.1, 0.0, floor_z_m=0.0)
    assert lift[5] > 0.0 and lift[2] > resting[2]


def test_a_stale_sample_is_predicted_over_the_last_quarter_second_only():
    from flightctl.estimation.pipeline import MAX_SPAN_S

    p = SetpointPipeline(0.135, 0.012, 0.028, 9.81)
    for k in range(100):
        p.record(k * 0.01, 0.0, 0.0, 0.028 * 9.81)
    x = np.zeros(12)
    x[2], x[3] = 1.0, 1.0                              # 1 m/s east, hovering thrust
    out = p.predict(x, 0.0, 1.0, 0.01)                 # a sample 1 s old
    assert out[0] == pytest.approx(MAX_SPAN_S * 1.0, abs=1e-6)
    assert out[2] == pytest.approx(1.0, abs=1e-6)
