"""The safety stage: what the tick knows of the vehicle, the deck, the link and the planner,
as the safety monitor's inputs; the monitor's action, its events, and the preflight checks.

A drone resting on the floor before the flight may send bit-identical telemetry (a simulated
estimate has no noise), so frozen telemetry counts from when the flight began: a stuck
estimator is still caught within ``frozen_telemetry_s`` of takeoff. Telemetry older than the
hold limit makes the position a prediction: its uncertainty is then infinite.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from flightctl.mission import AIRBORNE_PHASES, Phase
from flightctl.safety import (
    SafetyAction,
    SafetyConfig,
    SafetyEvent,
    SafetyInputs,
    SafetyMonitor,
    preflight_checks,
)
from flightctl.types import VehicleObservation

Vec3 = tuple[float, float, float]


class SafetyStage:
    """The stage of the module docstring; ``preflight_failed`` are the checks failing at the
    last tick (empty once they pass)."""

    def __init__(self, cfg: SafetyConfig, params_verified: bool,
                 event: Callable[[float, str, dict[str, Any]], None]) -> None:
        self.cfg, self.params_verified, self.event = cfg, params_verified, event
        self.monitor = SafetyMonitor(cfg)
        self.events: list[SafetyEvent] = []
        self.preflight_failed: tuple[str, ...] = ()
        self.operator_stop = False
        self.operator_land = False
        self._airborne_since: float | None = None
        self.positioning_age: Callable[[], float] | None = None
        """Seconds since the last external position went to the Crazyflie (set when motion
        capture positions it)."""

    def update(self, now: float, phase: Phase, obs: VehicleObservation | None, tel_age: float,
               frozen: float, platform_age: float, pos: Vec3,
               position_std: Callable[[], float], solver_failures: int, link_ok: bool,
               takeoff_plan_ok: bool) -> tuple[SafetyAction, SafetyInputs, bool, float]:
        """(action, the monitor's inputs, airborne, position 1-sigma [m]) for this tick."""
        airborne = phase in AIRBORNE_PHASES or bool(obs and obs.flying)
        if not airborne:
            self._airborne_since = None
        else:
            if self._airborne_since is None:
                self._airborne_since = now
            frozen = min(frozen, now - self._airborne_since)
        std = position_std() if tel_age <= self.cfg.telemetry_hold_s else math.inf
        sin = SafetyInputs(
            t_s=now, telemetry_age_s=tel_age, telemetry_finite=bool(obs and obs.finite),
            telemetry_frozen_s=frozen, platform_age_s=platform_age,
            battery_v=obs.vbat_v if obs else math.nan, low_power_flag=bool(obs and obs.low_power),
            tumbled=bool(obs and obs.tumbled), crashed=bool(obs and obs.crashed),
            locked=bool(obs and obs.locked), vehicle_pos_m=pos,
            solver_failures_in_row=solver_failures, operator_stop=self.operator_stop,
            operator_land=self.operator_land, airborne=airborne, link_ok=link_ok,
            params_verified=self.params_verified, position_std_m=std,
            takeoff_plan_ok=takeoff_plan_ok,
            positioning_age_s=self.positioning_age() if self.positioning_age else 0.0)
        action, events = self.monitor.update(sin)
        for ev in events:
            self.events.append(ev)
            self.event(now, "safety", {"action": ev.action.name, "reason": ev.reason})
        self.preflight_failed = tuple(preflight_checks(sin, self.cfg))
        return action, sin, airborne, std
