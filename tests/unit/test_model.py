import numpy as np
import pytest

from flightctl.model import hover_model, hover_trim, jacobians, state_derivative
from flightctl.model.analysis import PAPER_BD, controllability_rank, model_report
from flightctl.model.layout import STATE_NAMES
from flightctl.vehicle import load_vehicle

V = load_vehicle()


def test_symmetric_trim_is_an_equilibrium():
    u = hover_trim(V)
    assert u == pytest.approx(np.full(4, 0.5689), abs=1e-4)
    assert np.max(np.abs(state_derivative(V, np.zeros(12), u))) < 1e-9


def test_papers_hover_input_is_not_an_equilibrium():
    u_lin = np.array([0.5837, 0.5532, 0.5837, 0.5532])
    r_dot = state_derivative(V, np.zeros(12), u_lin)[11]
    assert abs(r_dot) > 1.0  # erratum 6: it spins the vehicle in yaw


@pytest.mark.parametrize("seed", range(5))
def test_analytic_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(0, 0.4, 12)
    u = rng.uniform(0.2, 0.9, 4)
    A, B = jacobians(V, x, u)
    h = 1e-6
    A_fd = np.column_stack([(state_derivative(V, x + h * e, u) - state_derivative(V, x - h * e, u))
                            / (2 * h) for e in np.eye(12)])
    B_fd = np.column_stack([(state_derivative(V, x, u + h * e) - state_derivative(V, x, u - h * e))
                            / (2 * h) for e in np.eye(4)])
    np.testing.assert_allclose(A, A_fd, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(B, B_fd, rtol=1e-5, atol=1e-6)


def test_bd_matches_the_paper_where_the_physics_agrees():
    m = hover_model(V, 0.01)
    for row in ("z", "vz", "psi", "r"):
        i = STATE_NAMES.index(row)
        np.testing.assert_allclose(m.Bd[i], PAPER_BD[i], rtol=0.04)
    # Roll/pitch: the paper's moment arm is twice the real one (erratum 7).
    i = STATE_NAMES.index("q")
    np.testing.assert_allclose(np.abs(m.Bd[i]) / np.abs(PAPER_BD[i]), 0.5, atol=0.03)


def test_spectrum_and_controllability():
    m = hover_model(V, 0.01)
    eig = np.linalg.eigvals(m.Ad)
    np.testing.assert_allclose(eig, 1.0, atol=1e-9)
    assert controllability_rank(m.Ad, m.Bd) == 12
    rep = model_report(m)
    assert np.array(rep["Ad"]).shape == (12, 12) and np.array(rep["Bd"]).shape == (12, 4)
    assert rep["controllability_rank"] == 12


def test_zoh_matches_integration_of_the_linear_model():
    m = hover_model(V, 0.01)
    from scipy.integrate import solve_ivp

    du = np.array([0.02, -0.01, 0.0, 0.01])
    x0 = np.zeros(12)
    sol = solve_ivp(lambda t, x: m.A @ x + m.B @ du, (0, 0.01), x0, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(sol.y[:, -1], m.Bd @ du, rtol=1e-6, atol=1e-12)


def test_thrust_axis_is_the_third_column_of_the_rotation():
    from flightctl.model.dynamics import rotation_zyx, thrust_axis

    rng = np.random.default_rng(3)
    for phi, theta, psi in rng.uniform(-1.5, 1.5, (20, 3)):
        np.testing.assert_allclose(thrust_axis(phi, theta, psi),
                                   rotation_zyx(phi, theta, psi)[:, 2], atol=1e-15)
