"""A landing the deck cannot hold fails as it would: lock-step through the simulated firmware
on the 1 m/s ellipse (8 m/s^2 at its ends), the feet's friction at the default rubber foot and
at one too slippery for the ends."""

from __future__ import annotations

import pytest

from flightctl.flightconfig import FlightConfig
from flightctl.vehicle import load_vehicle
from sim.lockstep_landing import LandingRunConfig, run_landing_firmware
from sim.plant import DEFAULT_FRICTION_MU

pytestmark = pytest.mark.slow


def _land(mu: float) -> dict:
    return run_landing_firmware(load_vehicle(), "ellipse", FlightConfig(),
                                LandingRunConfig(noise="seed", seed=0, friction_mu=mu))


def test_the_rubber_foot_holds_on_the_ellipse_and_a_slippery_one_slides_off():
    held = _land(DEFAULT_FRICTION_MU)
    assert held["landed"], held["failures"] if "failures" in held else held["final_phase"]
    (td,) = held["touchdowns"]
    assert td["surface"] == "deck" and td["stayed"] is True
    # mu 0.3 holds 2.9 m/s^2: the same touchdown, and the deck's next end pulls it away.
    slid = _land(0.3)
    (td_slid,) = slid["touchdowns"]
    assert td_slid["inside_deck"] and td_slid["stayed"] is False
    assert not slid["landed"]
