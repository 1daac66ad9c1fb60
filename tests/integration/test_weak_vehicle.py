"""A vehicle short of climb (thrust x0.7: thrust-to-weight 1.12) in lock-step through the
simulated firmware: it says so, waits for a deck it has watched for follow_memory_s, and lands
on the line."""

from __future__ import annotations

import pytest

from flightctl.flightconfig import FlightConfig
from flightctl.vehicle import load_vehicle
from sim.lockstep_landing import LandingRunConfig, run_landing_firmware

pytestmark = pytest.mark.slow


class _Events:
    def __init__(self) -> None:
        self.events: list[tuple[float, str, dict]] = []

    def event(self, t: float, kind: str, data: dict) -> None:
        self.events.append((t, kind, data))

    def record(self, tick: object, truth: object) -> None:
        pass


def test_a_weak_vehicle_waits_for_a_calm_deck_then_lands_on_the_line():
    rec = _Events()
    flight = FlightConfig()
    summary = run_landing_firmware(
        load_vehicle(), "line", flight,
        LandingRunConfig(noise="seed", seed=0, latency_s=0.01, loss=0.02, thrust_scale=0.7),
        recorder=rec)
    assert summary["landed"] and summary["aborts"] == 0
    weak = [d for _, kind, d in rec.events if kind == "descent_needs_calm_deck"]
    assert len(weak) == 1 and weak[0]["climb_mps2"] < 0.25 < weak[0]["follow_acc_mps2"]
    phases = {p["name"]: p["t_s"] for p in summary["phases"]}
    assert phases["DESCEND"] - phases["APPROACH"] >= flight.follow_memory_s
