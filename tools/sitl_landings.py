"""Land N times on the SITL through cflib (seeds 0..N-1) and report the success rate.

    .venv/bin/python tools/sitl_landings.py --scenario ellipse --seeds 10 \
        [--latency-ms 10 --loss 0.02] [--beacon-rate 10 [--beacon-noise 0.02 \
        --beacon-vel-noise 0.02 --beacon-latency-ms 50]] [--beacon-message MSG] \
        [--positioning mocap] [--platform-source mocap] [--json]

The beacon defaults to the demo's (100 Hz FOLLOW_TARGET, 5 mm, exact velocity, 20 ms);
below 100 Hz the loop predicts the deck with the route model.

Each run is a full `flightctl demo`-style SITL flight (world process, real cflib over UDP),
with the SITL's link impairments applied both ways.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time

from flightctl.alignment import load_alignment
from flightctl.fly import demo


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--scenario", default="ellipse")
    p.add_argument("--speed", type=float, default=1.0)
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--latency-ms", type=float, default=0.0)
    p.add_argument("--loss", type=float, default=0.0)
    p.add_argument("--beacon-rate", type=float, default=100.0)
    p.add_argument("--beacon-noise", type=float, default=0.005, help="horizontal sigma [m]")
    p.add_argument("--beacon-vel-noise", type=float, default=0.0, help="[m/s]")
    p.add_argument("--beacon-latency-ms", type=float, default=20.0)
    p.add_argument("--beacon-message", default="global_position_int",
                   help="global_position_int, or a rover autopilot's local_position_ned, "
                        "odometry or att_pos_mocap (the bridge reads the local frame)")
    p.add_argument("--positioning", choices=("deck", "mocap"), default="deck",
                   help="the drone's position from its deck, or from the world's motion "
                        "capture sent to it as external pose")
    p.add_argument("--platform-source", choices=("beacon", "mocap"), default="beacon",
                   help="the deck's position from the beacon, or its mocap body")
    p.add_argument("--alignment", help="an alignment file (flightctl align) applied to the "
                                       "beacon's fixes")
    p.add_argument("--sitl-args", default="",
                   help="more world options, one string (e.g. '--realtime 5')")
    p.add_argument("--out", default="out/sitl_landings")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    extra = ("--latency-ms", str(a.latency_ms), "--loss", str(a.loss),
             *shlex.split(a.sitl_args))
    rows = []
    for seed in range(a.first_seed, a.first_seed + a.seeds):
        t0 = time.monotonic()
        s = demo(a.scenario, a.speed, f"{a.out}/{a.scenario}-{seed}", seed, extra, plots=False,
                 beacon_hz=a.beacon_rate, beacon_noise_m=a.beacon_noise,
                 beacon_latency_ms=a.beacon_latency_ms,
                 beacon_vel_noise_mps=a.beacon_vel_noise, beacon_message=a.beacon_message,
                 alignment=load_alignment(a.alignment) if a.alignment else None,
                 positioning=a.positioning, mocap_deck=a.platform_source == "mocap")
        row = {"seed": seed, "landed": s["landed"], "final_phase": s["final_phase"],
               "offset_m": s["touchdown_offset_m"], "rel_speed_mps": s["rel_speed_mps"],
               "tilt_deg": s["tilt_deg"], "time_to_land_s": s["time_to_land_s"],
               "aborts": s["aborts"], "tick_ms": s["tick_ms"], "tick_cpu_ms": s["tick_cpu_ms"],
               "overruns": s["overruns"], "pre_tick_ms": s.get("pre_tick_ms"),
               "preview_ahead": s.get("preview_ahead"),
               "lateness_ms": s["lateness_ms"], "late_ticks": s["late_ticks"],
               "wall_s": round(time.monotonic() - t0, 1),
               # why a flight did not land: the definition's checks and the safety events
               "landing_checks": s["landing_checks"],
               "safety_events": [e["reason"] for e in s["safety_events"]]}
        mocap = (s.get("sitl") or {}).get("mocap")
        if mocap is not None:   # capture -> Crazyflie, and the sends' gaps in flight
            row["mocap_latency_ms"] = mocap["extpos"]["latency_ms"]
            row["extpos_gap_ms"] = ((s.get("positioning") or {}).get("extpos_in_flight")
                                    or {}).get("gap_ms")
        rows.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
    landed = sum(r["landed"] for r in rows)
    p99 = max(r["tick_ms"]["p99"] for r in rows)
    out = {"scenario": a.scenario, "speed_mps": a.speed, "latency_ms": a.latency_ms,
           "loss": a.loss, "beacon_rate_hz": a.beacon_rate, "runs": len(rows), "landed": landed,
           "worst_tick_p99_ms": p99, "overruns": sum(r["overruns"] for r in rows),
           "runs_detail": rows}
    if a.json:
        print(json.dumps(out))
    else:
        for r in rows:
            if not r["landed"]:
                checks = r["landing_checks"] or {}
                failed = [k for k, ok in checks.items() if not ok] if isinstance(checks, dict) \
                    else checks
                print(f"seed {r['seed']}: not landed, final {r['final_phase']}, failed checks "
                      f"{failed}, safety events {r['safety_events']}")
        print(f"{a.scenario} at {a.speed} m/s, latency {a.latency_ms} ms, loss {a.loss}: "
              f"{landed}/{len(rows)} landed; worst tick p99 {p99:.2f} ms; "
              f"overruns {out['overruns']}")
    return 0 if landed == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
