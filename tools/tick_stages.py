"""Where a flight-loop tick's time goes: one landing with every stage of the tick timed.

    .venv/bin/python tools/tick_stages.py [--scenario line] [--sitl [--beacon-hz HZ]] [--json]

Without ``--sitl``: a lock-step landing through the simulated firmware (attitude setpoints, no
sockets). With it: a full SITL flight (world process, real cflib over UDP, signed beacon, 10
ms latency and 2 % loss as in the Monte Carlo batches; ``--beacon-hz 10`` flies the GPS-rate beacon,
2 cm, 2 cm/s and 50 ms latency, through the route model and the turn UKF). Each stage is
wrapped in a wall-clock timer (about 1 us per call of overhead); the table lists p50 / p99 /
mean per stage, largest total first, under the loop's own tick figures. Stages nest
(AttitudeMpc.step is inside FlightLoop._control; CondensedQP.solve inside it).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections import defaultdict
from typing import Any

import numpy as np

import flightctl.control.attitude_mpc as attitude_mpc
import flightctl.control.condensed as condensed
import flightctl.estimation.platform as platform
import flightctl.estimation.route as route
import flightctl.estimation.turn as turn
import flightctl.loop as loop_module
from flightctl.safety.monitor import SafetyMonitor

TIMES: dict[str, list[float]] = defaultdict(list)


def _timed(owner: Any, name: str, label: str) -> None:
    inner = getattr(owner, name)

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            TIMES[label].append((time.perf_counter() - t0) * 1e3)

    setattr(owner, name, wrapper)


def _instrument(sitl: bool) -> None:
    for name in ("tick", "_vehicle_estimate", "_platform_estimate", "_platform_preview",
                 "_deck_acc", "_control", "_override", "warm_up", "fuse_ahead"):
        _timed(loop_module.FlightLoop, name, f"FlightLoop.{name}")
    _timed(SafetyMonitor, "update", "SafetyMonitor.update")
    _timed(loop_module, "mission_step", "mission_step")
    _timed(attitude_mpc.AttitudeMpc, "step", "AttitudeMpc.step")
    _timed(attitude_mpc.AttitudeMpc, "reference", "AttitudeMpc.reference")
    _timed(condensed.CondensedQP, "solve", "CondensedQP.solve")
    _timed(condensed.CondensedQP, "predict", "CondensedQP.predict")
    _timed(platform.JerkPredictor, "update", "JerkPredictor.update")
    _timed(platform.JerkPredictor, "predict", "JerkPredictor.predict")
    _timed(turn.TurnPredictor, "update", "TurnPredictor.update")
    _timed(turn.TurnPredictor, "predict", "TurnPredictor.predict")
    _timed(route.RoutePredictor, "update", "RoutePredictor.update")
    _timed(route.RoutePredictor, "predict", "RoutePredictor.predict")
    if sitl:
        import flightctl.link.io as link_io

        _timed(link_io.LinkVehicleIO, "observe", "LinkVehicleIO.observe")
        _timed(link_io.LinkVehicleIO, "send", "LinkVehicleIO.send")


def _fly(scenario: str, sitl: bool, beacon_hz: float) -> dict[str, Any]:
    if sitl:
        from flightctl.fly import demo
        from sim.lockstep_landing import GPS_BEACON

        gps = {} if beacon_hz >= 99 else {
            "beacon_noise_m": GPS_BEACON["beacon_noise_m"],
            "beacon_latency_ms": GPS_BEACON["beacon_latency_s"] * 1e3,
            "beacon_vel_noise_mps": GPS_BEACON["beacon_vel_noise_mps"]}
        with tempfile.TemporaryDirectory() as out:
            return demo(scenario, 1.0, out, 0, ("--latency-ms", "10", "--loss", "0.02"),
                        plots=False, beacon_hz=beacon_hz, **gps)
    from flightctl.flightconfig import FlightConfig
    from flightctl.vehicle import load_vehicle
    from sim.lockstep_landing import LandingRunConfig, run_landing_firmware

    return run_landing_firmware(load_vehicle(), scenario, FlightConfig(),
                                LandingRunConfig(duration_s=30.0))


def pct(v: list[float], q: float) -> float:
    return float(np.percentile(v, q))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="line")
    p.add_argument("--sitl", action="store_true", help="a real-time SITL flight over cflib")
    p.add_argument("--beacon-hz", type=float, default=100.0,
                   help="with --sitl: the beacon's rate (below 99: the route model)")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    _instrument(a.sitl)
    s = _fly(a.scenario, a.sitl, a.beacon_hz)
    stages = sorted(TIMES.items(), key=lambda kv: -sum(kv[1]))
    out = {"landed": s["landed"], "tick_ms": s["tick_ms"], "tick_cpu_ms": s.get("tick_cpu_ms"),
           "overruns": s["overruns"],
           "stages_ms": {k: {"calls": len(v), "p50": pct(v, 50), "p99": pct(v, 99),
                             "mean": float(np.mean(v))} for k, v in stages}}
    if a.json:
        print(json.dumps(out))
        return 0
    t = s["tick_ms"]
    print(f"{'SITL' if a.sitl else 'lock-step'} {a.scenario}: landed {s['landed']}; loop tick "
          f"p50 {t['p50']:.3f} / p99 {t['p99']:.3f} / max {t['max']:.3f} ms, "
          f"overruns {s['overruns']}")
    for name, st in out["stages_ms"].items():
        print(f"  {name:30s} {st['calls']:5d} calls  p50 {st['p50']:.3f}  p99 {st['p99']:.3f}"
              f"  mean {st['mean']:.3f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
