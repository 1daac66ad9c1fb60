"""Replay the real car track (tests/data/around-visnjan-with-car.gpx) as the signed beacon
through the bridge and compare the constant-velocity and turn predictors at 0.05, 0.1 and
0.5 s ahead (the turn predictor must win at 0.5 s on turns).

    .venv/bin/python tools/beacon_prediction.py [--scale 1.0] [--duration S] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim.beacon import BeaconConfig  # noqa: E402
from sim.beacon_replay import replay_through_bridge, score_predictors  # noqa: E402
from sim.paths import make_path  # noqa: E402

GPX = ROOT / "tests" / "data" / "around-visnjan-with-car.gpx"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scale", type=float, default=1.0, help="path scale (0.1: deck-sized)")
    p.add_argument("--duration", type=float, help="seconds of the track (default: all)")
    p.add_argument("--noise", type=float, default=0.02, help="beacon horizontal sigma [m]")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    path = make_path(path_file=GPX, path_scale=args.scale)
    duration = args.duration or path.t_end  # type: ignore[attr-defined]
    cfg = BeaconConfig(sigma_h_m=args.noise, sigma_v_m=2 * args.noise,
                       sigma_vel_mps=args.noise, seed=1)
    fixes = replay_through_bridge(path, duration, cfg)
    result = score_predictors(path, fixes, cfg.sigma_h_m, cfg.sigma_v_m, cfg.sigma_vel_mps)
    result.update({"track": GPX.name, "scale": args.scale, "duration_s": duration,
                   "beacon": {"rate_hz": cfg.rate_hz, "sigma_h_m": cfg.sigma_h_m,
                              "latency_s": cfg.latency_s}})
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"{GPX.name} x{args.scale}, {duration:.0f} s, {result['fixes']} fixes accepted "
          f"through the bridge (10 Hz, sigma {cfg.sigma_h_m * 100:.0f} cm, 50 ms latency)")
    print(f"{'model':6} {'ahead':>6} {'all rms':>9} {'turning rms':>12} {'p95':>8} "
          f"{'straight rms':>13}")
    for name, per in result["models"].items():
        for h, r in per.items():
            print(f"{name:6} {float(h):5.2f}s {r['all']['rms_m'] * 100:7.2f}cm "
                  f"{r['turning']['rms_m'] * 100:10.2f}cm {r['turning']['p95_m'] * 100:6.2f}cm "
                  f"{r['straight']['rms_m'] * 100:11.2f}cm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
