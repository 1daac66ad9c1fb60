"""Landing success over many seeds in lock-step (`flightctl sim --land --noise seed`).

    .venv/bin/python tools/lockstep_landings.py --scenario line --speed 1.0 --seeds 200 \
        [--through-firmware] [--beacon-rate 10 [--platform-model route|turn]] \
        [--workers 2] [--json]

Motor-level commands by default (the paper's setup); ``--through-firmware`` sends attitude
setpoints through the simulated firmware instead. ``--beacon-rate`` replaces the per-tick
platform fix by the GPS-rate beacon (2 cm, 2 cm/s, 50 ms latency at that rate). Prints the success
rate with a Wilson 95 % interval and the failure reasons.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from typing import Any


def _one(job: tuple[str, float, int, bool, float | None, str]) -> dict[str, Any]:
    from flightctl.flightconfig import FlightConfig, PlatformModel
    from flightctl.realtime import single_threaded_blas
    from flightctl.vehicle import load_vehicle
    from sim.lockstep_landing import (
        GPS_BEACON,
        LandingRunConfig,
        run_landing,
        run_landing_firmware,
    )
    from sim.paths import make_path

    scenario, speed, seed, firmware, beacon_hz, platform_model = job
    vehicle = load_vehicle()
    cfg = LandingRunConfig(noise="seed", seed=seed)
    if beacon_hz is not None:
        cfg = LandingRunConfig(noise="seed", seed=seed, duration_s=40.0, fix_hz=beacon_hz,
                               **GPS_BEACON)
    flight = FlightConfig().with_(platform_model=PlatformModel(platform_model))
    with single_threaded_blas():
        if firmware:
            s = run_landing_firmware(vehicle, scenario, flight, cfg, speed)
        else:
            s = run_landing(vehicle, make_path(scenario, speed_mps=speed), flight, cfg)
    failed = [k for k, ok in (s["landing_checks"] or {}).items() if not ok]
    return {"seed": seed, "landed": s["landed"], "final_phase": s["final_phase"],
            "failed_checks": failed, "time_to_land_s": s["time_to_land_s"],
            "aborts": s["aborts"]}


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for k successes in n trials."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--scenario", default="line")
    p.add_argument("--speed", type=float, default=1.0)
    p.add_argument("--seeds", type=int, default=200)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--through-firmware", action="store_true")
    p.add_argument("--beacon-rate", type=float, help="platform fixes from a beacon at this rate")
    p.add_argument("--platform-model", choices=("route", "turn"), default="route",
                   help="the platform estimator below 100 Hz")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    jobs = [(a.scenario, a.speed, s, a.through_firmware, a.beacon_rate, a.platform_model)
            for s in range(a.seeds)]
    with ProcessPoolExecutor(a.workers) as ex:
        rows = list(ex.map(_one, jobs, chunksize=4))
    landed = sum(r["landed"] for r in rows)
    reasons: Counter[str] = Counter()
    for r in rows:
        if not r["landed"]:
            reasons[r["final_phase"] + (":" + ",".join(r["failed_checks"])
                                        if r["failed_checks"] else "")] += 1
    times = sorted(r["time_to_land_s"] for r in rows if r["landed"] and r["time_to_land_s"])
    out = {"scenario": a.scenario, "speed_mps": a.speed, "firmware": a.through_firmware,
           "beacon_rate_hz": a.beacon_rate, "platform_model": a.platform_model,
           "runs": len(rows), "landed": landed, "success_rate": landed / len(rows),
           "ci95": wilson(landed, len(rows)), "failures": dict(reasons),
           "time_to_land_s": {"p50": times[len(times) // 2] if times else None,
                              "max": times[-1] if times else None}}
    if a.json:
        print(json.dumps(out))
    else:
        lo, hi = out["ci95"]
        print(f"{a.scenario} {a.speed} m/s{' (firmware)' if a.through_firmware else ''}: "
              f"{landed}/{len(rows)} landed ({100 * out['success_rate']:.1f} %, 95 % CI "
              f"{100 * lo:.1f}-{100 * hi:.1f} %); failures {dict(reasons)}; time to land "
              f"p50 {out['time_to_land_s']['p50']} s, max {out['time_to_land_s']['max']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
