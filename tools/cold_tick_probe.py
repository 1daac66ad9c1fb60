"""How much a flight-loop tick costs when it runs after a sleep, as at 100 Hz, against back to
back: the same lock-step landing through the simulated firmware, with an optional sleep
before every tick (the loop's own tick timing is unchanged).

    .venv/bin/python tools/cold_tick_probe.py [--sleep-ms 8] [--scenario line]

Prints the tick's wall and thread-CPU p50 / p99 for back-to-back ticks, for ticks after the
sleep, and for ticks after the sleep and the loop's warm-up (``FlightLoop.warm_up``, run as the
real-time loop runs it: right before the tick, no sleep in between). A thread that sleeps
comes back to cold caches: the gap between the first two rows is why the loop warms up.
"""

from __future__ import annotations

import argparse
import json
import time

from flightctl.flightconfig import FlightConfig
from flightctl.loop import FlightLoop
from flightctl.vehicle import load_vehicle
from sim.lockstep_landing import LandingRunConfig, run_landing_firmware


def _run(scenario: str, sleep_s: float, warm_up: bool = False) -> dict[str, dict[str, float]]:
    original = FlightLoop.tick

    def tick(self: FlightLoop, now: float, lateness_s: float = 0.0):  # type: ignore[no-untyped-def]
        if sleep_s > 0:
            time.sleep(sleep_s)
        if warm_up:
            self.prepare_warm_up()
            self.warm_up()
        return original(self, now, lateness_s)

    FlightLoop.tick = tick  # type: ignore[method-assign]
    try:
        s = run_landing_firmware(load_vehicle(), scenario, FlightConfig(), LandingRunConfig())
    finally:
        FlightLoop.tick = original  # type: ignore[method-assign]
    return {"wall_ms": {k: round(s["tick_ms"][k], 3) for k in ("p50", "p99")},
            "cpu_ms": {k: round(s["tick_cpu_ms"][k], 3) for k in ("p50", "p99")}}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--sleep-ms", type=float, default=8.0)
    p.add_argument("--scenario", default="line")
    a = p.parse_args()
    sleep_s = a.sleep_ms / 1e3
    print(json.dumps({"back_to_back": _run(a.scenario, 0.0),
                      f"after_{a.sleep_ms:g}ms_sleep": _run(a.scenario, sleep_s),
                      f"after_{a.sleep_ms:g}ms_sleep_and_the_warm_up":
                      _run(a.scenario, sleep_s, warm_up=True)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
