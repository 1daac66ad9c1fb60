"""The plant's deck and floor contact: Coulomb friction of the feet (sim/plant.py), so that a
deck accelerating harder than mu g carries a resting drone along only in part."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightctl.vehicle import load_vehicle
from sim.plant import DEFAULT_FRICTION_MU, QuadrotorPlant

DECK_Z = 0.1


def _on_accelerating_deck(acc_mps2: float, mu: float, seconds: float = 0.5,
                          rel_vel0: float = 0.0, thrust_n: float = 0.0
                          ) -> tuple[QuadrotorPlant, float]:
    """A drone resting on an endless deck that accelerates along x from rest at ``acc_mps2``;
    the plant after ``seconds`` and the deck's velocity at its last step (the contact sees
    the surface as it was when the step began)."""
    plant = QuadrotorPlant(load_vehicle(), 0.001, floor_z_m=0.0, friction_mu=mu)

    def support(x: float, y: float) -> tuple[float, float, float, str]:
        return DECK_Z, acc_mps2 * plant.time_s, 0.0, "deck"

    plant.support = support
    plant.state.pos = np.array([0.0, 0.0, DECK_Z])
    plant.state.vel = np.array([rel_vel0, 0.0, 0.0])
    plant.state.thrusts = np.full(4, thrust_n / 4.0)   # spun up already: no motor lag
    plant.contact, plant.contact_surface = True, "deck"
    for _ in range(round(seconds / 0.001)):
        plant.advance_thrust([thrust_n / 4.0] * 4, 0.001)
    return plant, acc_mps2 * (plant.time_s - 0.001)


def test_a_deck_within_mu_g_carries_the_drone_along():
    plant, deck_v = _on_accelerating_deck(5.0, DEFAULT_FRICTION_MU)
    assert plant.state.vel[0] == pytest.approx(deck_v, abs=1e-9)


def test_a_deck_beyond_mu_g_slides_under_the_drone_at_mu_g():
    mu, g = DEFAULT_FRICTION_MU, load_vehicle().gravity_mps2
    plant, deck_v = _on_accelerating_deck(10.0, mu)
    assert plant.state.vel[0] == pytest.approx(mu * g * 0.5, rel=0.01)
    assert deck_v - plant.state.vel[0] > 1.0
    assert plant.contact and plant.state.pos[2] == pytest.approx(DECK_Z)


def test_thrust_lightens_the_feet_and_infinite_mu_never_slips():
    v = load_vehicle()
    half = 0.5 * v.mass_kg * v.gravity_mps2          # half the weight carried by the rotors
    plant, _ = _on_accelerating_deck(10.0, DEFAULT_FRICTION_MU, thrust_n=half)
    assert plant.state.vel[0] == pytest.approx(0.5 * DEFAULT_FRICTION_MU * v.gravity_mps2 * 0.5,
                                               rel=0.02)
    stuck, deck_v = _on_accelerating_deck(10.0, math.inf)
    assert stuck.state.vel[0] == pytest.approx(deck_v, abs=1e-9)


def test_a_sliding_touchdown_stops_within_its_friction_distance():
    mu, g = DEFAULT_FRICTION_MU, load_vehicle().gravity_mps2
    plant, _ = _on_accelerating_deck(0.0, mu, seconds=0.2, rel_vel0=0.4)
    assert plant.state.vel[0] == pytest.approx(0.0, abs=1e-9)
    assert plant.state.pos[0] == pytest.approx(0.4 ** 2 / (2 * mu * g), rel=0.05)


def test_a_negative_mu_is_refused():
    with pytest.raises(ValueError, match="friction_mu"):
        QuadrotorPlant(load_vehicle(), 0.001, floor_z_m=0.0, friction_mu=-0.1)
