"""The flight summary printed by ``fly``, ``demo`` and ``sim --land``.

Touchdown facts come from ground truth when there is one (simulation) and from the loop's own
estimate otherwise; ``landed`` applies the product's landing definition
(:func:`flightctl.landing.judge_touchdown`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from flightctl.landing import judge_touchdown
from flightctl.loop import FlightLoop
from flightctl.stats import p50_p99_max


def summarise(loop: FlightLoop, touchdowns: list[dict[str, Any]],
              truth_to_loop_s: float = 0.0) -> dict[str, Any]:
    """The summary dict (see the module docstring); ``touchdowns`` are ground-truth records
    (possibly empty), stamped on the truth's clock: loop time = truth time +
    ``truth_to_loop_s`` (the SITL world starts after the loop's clock; lock-step shares it)."""
    phases = [{"name": n, "t_s": round(t, 3)} for n, t in loop.phases]
    approach = next((p["t_s"] for p in phases if p["name"] == "APPROACH"), None)
    td = touchdowns[0] if touchdowns else None
    est = loop.landing
    verdict: dict[str, Any] | None
    if td is None and est is not None and loop.mission.phase.name == "LANDED":
        # No ground truth (a real flight): judge the loop's own estimate at TOUCHDOWN.
        half_l, half_w = loop.cfg.deck_length_m / 2 - 0.01, loop.cfg.deck_width_m / 2 - 0.01
        inside = abs(est.offset_m[0]) <= half_l and abs(est.offset_m[1]) <= half_w
        verdict = judge_touchdown({"surface": "deck", "inside_deck": inside,
                                   "rel_speed_mps": est.rel_speed_mps, "tilt_deg": est.tilt_deg,
                                   "stayed": True})
    else:
        verdict = judge_touchdown(td) if td is not None else None
    comp = np.asarray(loop.stats.compute_ms)
    late = np.asarray(loop.stats.lateness_ms)
    out: dict[str, Any] = {
        "landed": bool(verdict and verdict["success"]) and loop.mission.phase.name == "LANDED",
        "final_phase": loop.mission.phase.name,
        "touchdown_offset_m": list(td["offset_m"]) if td else
        (list(est.offset_m) if est else None),
        "rel_speed_mps": list(td["rel_speed_mps"]) if td else
        (list(est.rel_speed_mps) if est else None),
        "tilt_deg": td["tilt_deg"] if td else (est.tilt_deg if est else None),
        "touchdown_source": "ground_truth" if td else ("estimate" if est else None),
        "landing_checks": verdict["checks"] if verdict else None,
        "time_to_land_s": (round(td["t_s"] + truth_to_loop_s - approach, 3)
                           if td and approach is not None else None),
        "phases": phases,
        "aborts": loop.aborts,
        "preflight_failed": list(loop.preflight_gave_up_on),
        "safety_events": [{"t_s": round(e.t_s, 3), "action": e.action.name, "reason": e.reason}
                          for e in loop.safety_events],
        "tick_ms": p50_p99_max(comp),
        "tick_cpu_ms": p50_p99_max(np.asarray(loop.stats.compute_cpu_ms)),
        # Real time only: the platform fusion and preview done ahead of each tick
        # (FlightLoop.fuse_ahead), and how the ticks used that preview.
        "pre_tick_ms": p50_p99_max(np.asarray(loop.stats.pre_tick_ms))
        if loop.stats.pre_tick_ms else None,
        "preview_ahead": {"reused": loop.stats.preview_reused,
                          "shifted": loop.stats.preview_shifted,
                          "redone": loop.stats.preview_redone}
        if loop.stats.pre_tick_ms else None,
        "lateness_ms": {"p50": float(np.percentile(late, 50)) if late.size else 0.0,
                        "p99": float(np.percentile(late, 99)) if late.size else 0.0,
                        "max": float(late.max()) if late.size else 0.0},
        "overruns": loop.stats.overruns,
        "late_ticks": int(np.sum(late > loop.ts * 1e3)),
        "ticks": loop.stats.ticks,
        "mpc_failed_solves": loop.mpc.failed_solves,
        # What the station learnt of the vehicle (None: not estimated on this actuation).
        "thrust_scale": {"value": round(loop.thrust_scale.scale, 4),
                         "sigma": round(math.sqrt(loop.thrust_scale.var), 4),
                         "updates": loop.thrust_scale.updates}
        if loop.thrust_scale is not None else None,
        "touchdowns": touchdowns,
    }
    if loop.realtime_priority is not None:
        out["realtime_priority"] = loop.realtime_priority
    if math.isnan(out["tick_ms"]["p50"]):
        out["tick_ms"] = {"p50": 0.0, "p99": 0.0, "max": 0.0}
    return out
