"""The fault-injection pieces without a SITL: the world's fault spec, the compute faults, the
link's corrupt-telemetry checks, the scenario table."""

from __future__ import annotations

import math

import pytest

from flightctl.faults.inject import ComputeFaults, FaultWindow, InjectedFaultError
from flightctl.faults.scenarios import SCENARIOS, by_name
from flightctl.link.io import LinkVehicleIO
from flightctl.link.telemetry import HealthSample, StateSample
from sim.world import Fault


def test_fault_parse_and_json():
    f = Fault.parse("outage:2.5:1")
    assert (f.kind, f.at_s, f.duration_s) == ("outage", 2.5, 1.0)
    assert Fault.parse("beacon_rogue:0:3:replay").value == "replay"
    assert Fault.from_json(b'{"kind": "loss", "duration_s": 1, "value": 0.2}').value == 0.2
    for bad in ("nope:1:1", "outage:1", "beacon_rogue:0:1:bogus", "loss:x:1"):
        with pytest.raises(ValueError):
            Fault.parse(bad)


def test_compute_faults_act_only_inside_their_window():
    f = ComputeFaults(solver_fail=FaultWindow("APPROACH", 0.2, 0.1),
                      raise_in_stage=FaultWindow("DESCEND", 0.0, 0.05))
    f.before_control(0.0, "TAKEOFF")
    assert not f.solver_fails(0.5)
    f.before_control(1.0, "APPROACH")
    assert not f.solver_fails(1.1) and f.solver_fails(1.25) and not f.solver_fails(1.31)
    with pytest.raises(InjectedFaultError):
        f.before_control(2.0, "DESCEND")
    f.before_control(2.06, "DESCEND")
    assert f.counts == {"solver_fail": 1, "raise_in_stage": 1}


class _Link:
    """The parts of CrazyflieLink LinkVehicleIO uses."""

    def __init__(self) -> None:
        self.state: StateSample | None = None
        self.health: HealthSample | None = None
        self.lost = False
        self.round_trip_s = 0.004

        class S:
            state_samples = 0
        self.stats = S()

    def keep_telemetry(self) -> None:
        pass

    def latest(self):
        return self.state, self.health

    def push(self, fw_ms: int, rx_s: float, pos: tuple[float, float, float]) -> None:
        self.state = StateSample(fw_ms, rx_s, pos, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0),
                                 (0.0, 0.0, 0.0))
        self.stats.state_samples += 1


def test_a_position_jump_and_non_finite_health_count_as_non_finite_telemetry():
    link = _Link()
    io = LinkVehicleIO(link, lambda m: m)  # type: ignore[arg-type]
    link.push(1000, 1.0, (-1.0, 0.0, 0.5))
    assert io.observe().finite
    link.push(1010, 1.01, (-0.99, 0.0, 0.5))          # 1 m/s: flown
    assert io.observe().finite
    link.push(1020, 1.02, (0.0, 0.0, 0.0))            # NaN estimate -> 0 mm on the wire
    assert not io.observe().finite
    link.push(2020, 1.03, (0.5, 0.0, 0.3))            # a burst after 1 s of firmware time
    assert io.observe().finite
    link.health = HealthSample(2020, 1.03, 3.9, 0, 0, (math.nan, 1e-6, 1e-6))
    assert not io.observe().finite


def test_the_scenario_table():
    names = [s.name for s in SCENARIOS]
    assert len(names) == len(set(names)) >= 30
    groups = {s.group for s in SCENARIOS}
    assert groups == {"radio", "beacon", "telemetry", "compute", "operator"}
    assert [s.name for s in by_name(["telemetry_nan"])] == ["telemetry_nan"]
    with pytest.raises(KeyError):
        by_name(["no_such_scenario"])
