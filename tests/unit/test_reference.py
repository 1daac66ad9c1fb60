"""Flatness: the attitude whose thrust axis points along a + g e3 (tilt clipped)."""

import numpy as np
import pytest

from flightctl.control.reference import flat_attitude
from flightctl.model.dynamics import rotation_zyx

G = 9.81


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_the_flat_attitude_points_the_thrust_axis_along_a_plus_g(yaw):
    rng = np.random.default_rng(4)
    acc = rng.normal(0.0, 3.0, (50, 3))
    phi, theta, norm = flat_attitude(acc, G, max_tilt_rad=1.5, yaw_rad=yaw)
    t = acc + np.array([0.0, 0.0, G])
    t[:, 2] = np.maximum(t[:, 2], 0.2 * G)
    for k in range(len(acc)):
        axis = rotation_zyx(phi[k], theta[k], yaw) @ [0.0, 0.0, 1.0]
        tilt = np.arccos(t[k, 2] / np.linalg.norm(t[k]))
        if tilt < 1.5:
            assert axis == pytest.approx(t[k] / np.linalg.norm(t[k]), abs=1e-12)
            assert norm[k] == pytest.approx(np.linalg.norm(t[k]), rel=1e-12)


def test_a_clipped_tilt_keeps_its_direction_and_stops_at_the_bound():
    acc = np.array([[30.0, 40.0, 0.0], [-5.0, 0.0, -20.0], [0.0, 0.0, 0.0]])
    phi, theta, _ = flat_attitude(acc, G, max_tilt_rad=0.5)
    for k, a in enumerate(acc[:2]):
        axis = rotation_zyx(phi[k], theta[k], 0.0) @ [0.0, 0.0, 1.0]
        assert np.arccos(axis[2]) == pytest.approx(0.5, abs=1e-12)
        assert np.arctan2(axis[1], axis[0]) == pytest.approx(np.arctan2(a[1], a[0]), abs=1e-12)
    assert (phi[2], theta[2]) == (0.0, 0.0)   # hover: level
