"""Track (or land on) the random platform motions of sim/path_family.py: divergences, the
tracking error after the drone first came within 5 cm, and landings through the simulated
firmware over an impaired link.

    python tools/path_family.py --paths 200                    # tracking, lock-step
    python tools/path_family.py --paths 50 --land --latency-ms 10 --loss 0.02
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from flightctl.montecarlo import map_unordered, wilson

ENTRY_M = 0.05
"""The drone has reached the deck once its horizontal error is below this."""
WITHIN_ACC_MPS2 = 4.0


def track(job: tuple[int, float]) -> dict[str, Any]:
    """Lock-step tracking of path ``seed`` (seed noise): diverged, error after entry."""
    from flightctl.control.config import preset
    from flightctl.vehicle import load_vehicle
    from sim.lockstep import LockstepConfig, LockstepRun
    from sim.path_family import family_path

    seed, duration = job
    path = family_path(seed, duration)
    metrics, trace = LockstepRun(load_vehicle(), path, preset("default"),
                                 LockstepConfig(duration_s=duration, noise="seed",
                                                seed=seed)).run()
    a = trace.arrays()
    err = np.linalg.norm(a["pos"] - a["target_pos"], axis=1)
    inside = np.flatnonzero(np.linalg.norm((a["pos"] - a["target_pos"])[:, :2], axis=1)
                            < ENTRY_M)
    after = err[inside[0]:] if inside.size else err[:0]
    return {"seed": seed, "peak_acc_mps2": round(path.peak_acc_mps2, 3),
            "diverged": bool(metrics["diverged"]),
            "entry_s": float(a["t"][inside[0]]) if inside.size else None,
            "rms_after_m": float(np.sqrt(np.mean(after ** 2))) if after.size else None,
            "max_after_m": float(after.max()) if after.size else None}


def land(job: tuple[int, float, float, float]) -> dict[str, Any]:
    """A landing on path ``seed`` through the simulated firmware (attitude setpoints). The
    deck is already under way: the path starts 2-12 s into its motion (seeded), and it moves
    from the first tick, so the drone arrives in the middle of a manoeuvre, not on the first
    straight."""
    from flightctl.flightconfig import FlightConfig
    from flightctl.vehicle import load_vehicle
    from sim.lockstep_landing import LandingRunConfig, run_landing_firmware
    from sim.path_family import family_path

    seed, duration, latency_s, loss = job
    offset = float(np.random.default_rng(seed + 10_000).uniform(2.0, 12.0))
    path = family_path(seed, duration + offset)
    with tempfile.TemporaryDirectory() as tmp:
        csv = Path(tmp) / "path.csv"
        t = np.arange(0.0, duration, 0.01)
        rows = [path.sample(float(x) + offset).pos for x in t]
        csv.write_text("t,x,y\n" + "".join(f"{x:.2f},{p[0]:.6f},{p[1]:.6f}\n"
                                           for x, p in zip(t, rows, strict=True)))
        s = run_landing_firmware(load_vehicle(), "file", FlightConfig(),
                                 LandingRunConfig(noise="seed", seed=seed, latency_s=latency_s,
                                                  loss=loss, duration_s=duration,
                                                  platform_start_s=0.0),
                                 1.0, str(csv))
    return {"seed": seed, "offset_s": round(offset, 2),
            "peak_acc_mps2": round(path.peak_acc_mps2, 3),
            "landed": bool(s["landed"]), "final_phase": s["final_phase"],
            "time_to_land_s": s["time_to_land_s"], "aborts": s["aborts"]}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--paths", type=int, default=20, help="paths (seeds seed .. seed + N - 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=20.0, help="seconds per path")
    p.add_argument("--land", action="store_true", help="land through the simulated firmware")
    p.add_argument("--latency-ms", type=float, default=10.0, help="with --land [ms]")
    p.add_argument("--loss", type=float, default=0.02, help="with --land")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    seeds = range(args.seed, args.seed + args.paths)
    if args.land:
        jobs: list[Any] = [(s, args.duration, args.latency_ms / 1e3, args.loss) for s in seeds]
        rows = sorted(map_unordered(land, jobs, workers=args.workers), key=lambda r: r["seed"])
        landed = sum(r["landed"] for r in rows)
        lo, hi = wilson(landed, len(rows))
        summary: dict[str, Any] = {"paths": len(rows), "landed": landed,
                                   "ci95": [round(lo, 3), round(hi, 3)],
                                   "failed": [(r["seed"], r["final_phase"]) for r in rows
                                              if not r["landed"]]}
    else:
        rows = sorted(map_unordered(track, [(s, args.duration) for s in seeds],
                                    workers=args.workers), key=lambda r: r["seed"])
        within = [r for r in rows if r["peak_acc_mps2"] <= WITHIN_ACC_MPS2
                  and r["rms_after_m"] is not None]
        rms = [r["rms_after_m"] for r in within]
        summary = {"paths": len(rows), "diverged": [r["seed"] for r in rows if r["diverged"]],
                   "never_reached": [r["seed"] for r in rows if r["entry_s"] is None],
                   "within_4_mps2": len(within),
                   "rms_after_m": {"p50": float(np.median(rms)), "max": float(max(rms))}
                   if rms else None,
                   "worst": max(within, key=lambda r: r["rms_after_m"]) if within else None}
    if args.json:
        print(json.dumps({"summary": summary, "rows": rows}))
    else:
        for r in rows:
            print(r)
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
