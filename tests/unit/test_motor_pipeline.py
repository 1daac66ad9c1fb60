"""The motor-level latency compensation: the estimate carried through the commands in flight
and their torques, against the rigid-body model integrated finely, and the floor."""

from __future__ import annotations

import numpy as np

from flightctl.estimation.motor_pipeline import MotorPipeline
from flightctl.model.dynamics import state_derivative
from flightctl.model.linear import hover_model
from flightctl.vehicle import load_vehicle

V = load_vehicle()


def _rk4(x: np.ndarray, u_of_t, t0: float, t1: float, h: float = 1e-4) -> np.ndarray:
    t = t0
    while t < t1 - 1e-12:
        s = min(h, t1 - t)
        u = u_of_t(t + 0.5 * s)
        k1 = state_derivative(V, x, u)
        k2 = state_derivative(V, x + 0.5 * s * k1, u)
        k3 = state_derivative(V, x + 0.5 * s * k2, u)
        k4 = state_derivative(V, x + s * k3, u)
        x = x + s / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += s
    return x


def test_the_commands_in_flight_turn_the_body_as_the_model_says():
    trim = hover_model(V, 0.01).trim_u
    roll = trim + np.array([-0.08, -0.08, 0.08, 0.08])      # a roll torque, one sign
    p = MotorPipeline(V)
    uplink = 0.010
    for k in range(5):                                       # sent every 10 ms
        p.record(k * 0.01, roll if k >= 2 else trim)
    x0 = np.zeros(12)
    x0[2] = 0.5
    x0[3] = 1.0                                              # flying east at 1 m/s

    def acting(t: float) -> np.ndarray:
        return roll if t - uplink >= 0.02 else trim

    got = p.predict(x0, 0.0, 0.045, uplink, trim)
    want = _rk4(x0, acting, 0.0, 0.045)
    assert np.allclose(got, want, atol=2e-4), (got - want)
    held = x0.copy()
    held[0] += 0.045                                         # holding the sampled rates
    assert abs(got[9]) > 0.3 and abs(got[6]) > 5e-3          # it rolls: rate and angle
    assert np.abs(got - held)[[6, 9]].min() > 5e-3


def test_a_stopped_vehicle_on_the_floor_is_not_predicted_through_it():
    p = MotorPipeline(V)
    p.record(0.0, np.zeros(4))
    x0 = np.zeros(12)
    out = p.predict(x0, 0.0, 0.05, 0.01, np.zeros(4), floor_z_m=0.0)
    assert out[2] == 0.0 and out[5] >= 0.0


def test_a_stale_sample_is_predicted_over_the_last_quarter_second_only():
    trim = hover_model(V, 0.01).trim_u
    p = MotorPipeline(V)
    p.record(0.0, trim)
    x0 = np.zeros(12)
    x0[2], x0[3] = 1.0, 1.0
    out = p.predict(x0, 0.0, 5.0, 0.01, trim)
    assert abs(out[0] - 0.25) < 1e-3                         # 0.25 s at 1 m/s, not 5 s
