"""Offset-free height after take-off: how far a flight's hover settles from its target.

A lock-step flight through the firmware services (:func:`sim.lockstep_landing.
run_landing_firmware`) that holds TAKEOFF's hover point for ``hold_s`` (``MissionConfig.
takeoff_hold_s``) before it chases the deck. The result is the ground-truth height error

    e(t) = z(t) - (z_deck + h_hover)

over the window [t_takeoff + settle_s, t_takeoff + hold_s), t_takeoff the TAKEOFF entry:
its maximum |e| and its mean. A vehicle heavier or weaker than its file (the thrust-scale
estimate must absorb it) shows here as a steady sag.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from flightctl.flightconfig import FlightConfig
from flightctl.vehicle import Vehicle
from sim.lockstep_landing import LandingRunConfig, run_landing_firmware


@dataclass(frozen=True)
class HoverCheck:
    settle_s: float = 3.0     # the error counts from this long after TAKEOFF entry...
    hold_s: float = 4.0       # ...until TAKEOFF may end


class _TruthRecorder:
    """The loop's ticks with the plant's ground truth (the recorder interface of the
    lock-step harness)."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, str, float, float]] = []

    def event(self, *_: Any, **__: Any) -> None:
        return None

    def record(self, tick: Any, truth: tuple[np.ndarray, np.ndarray]) -> None:
        target = tick.target_pos
        self.rows.append((float(tick.t), str(tick.phase), float(truth[0][2]),
                          float(target[2]) if target is not None else float("nan")))


def hover_error(vehicle: Vehicle, cfg: LandingRunConfig, check: HoverCheck = HoverCheck(),
                flight: FlightConfig | None = None) -> dict[str, Any]:
    """Fly ``cfg`` (line scenario, the deck still while the vehicle hovers) and measure the
    module docstring's window: ``max_abs_m``, ``mean_m``, the summary's thrust scale."""
    flight = flight or FlightConfig()
    flight = flight.with_(mission=replace(flight.mission, takeoff_hold_s=check.hold_s))
    # The deck starts moving only after the hover, so the chase is the ordinary one.
    cfg = replace(cfg, platform_start_s=check.hold_s + 2.0,
                  duration_s=min(cfg.duration_s, check.hold_s + 1.0))
    rec = _TruthRecorder()
    summary = run_landing_firmware(vehicle, "line", flight, cfg, recorder=rec)
    t0 = next((p["t_s"] for p in summary["phases"] if p["name"] == "TAKEOFF"), None)
    if t0 is None:
        raise RuntimeError("the flight never took off")
    window = [(z - zt) for t, phase, z, zt in rec.rows
              if phase.endswith("TAKEOFF") and t0 + check.settle_s <= t < t0 + check.hold_s]
    if not window:
        raise RuntimeError("TAKEOFF ended before the hover window")
    err = np.asarray(window)
    return {"max_abs_m": float(np.max(np.abs(err))), "mean_m": float(np.mean(err)),
            "samples": int(err.size), "thrust_scale": summary.get("thrust_scale")}
