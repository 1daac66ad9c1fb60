"""The safety rules: pure functions from one sample of vehicle health to an action and reasons.

Each rule that fires yields a :class:`Finding`: a stable snake_case reason code and the action
it asks for. Codes of rules with two levels carry the threshold crossed, e.g.
``telemetry_stale_100ms`` (HOLD) and ``telemetry_stale_300ms`` (LAND_IN_PLACE); past the second
threshold both are reported. Apart from ``operator_stop`` and ``operator_land`` the rules only apply
while airborne.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

from flightctl.mission.phases import Demand
from flightctl.safety.config import SafetyConfig


class SafetyAction(Enum):
    """What the safety monitor asks for; the value is the severity rank (higher wins)."""

    NONE = 0
    """Nothing wrong."""
    HOLD = 1
    """Transient trouble: freeze the mission and hold position until it clears."""
    LAND_IN_PLACE = 2
    """Lasting trouble: descend to the floor where the vehicle is."""
    STOP = 3
    """The vehicle is upset (tumbled, crashed, locked): cut the motors."""
    EMERGENCY_STOP = 4
    """The operator pressed stop: cut the motors now."""


@dataclass(frozen=True)
class SafetyInputs:
    """One sample of everything the safety rules look at, at loop time ``t_s`` [s]."""

    t_s: float
    telemetry_age_s: float
    """Age of the latest vehicle telemetry [s]; inf if none was ever received."""
    telemetry_finite: bool
    """False if any value of the latest telemetry is NaN or infinite."""
    telemetry_frozen_s: float
    """How long the telemetry has been bit-identical [s]."""
    platform_age_s: float
    """Age of the latest valid platform sample [s]; inf if none was ever received."""
    battery_v: float
    """Battery voltage [V] (the monitor low-pass filters it before the rules see it)."""
    low_power_flag: bool
    """The firmware's power manager says lowPower."""
    tumbled: bool
    crashed: bool
    locked: bool
    """Supervisor bits."""
    vehicle_pos_m: tuple[float, float, float]
    """Estimated vehicle position [m], world ENU."""
    solver_failures_in_row: int
    """Consecutive failed MPC solves."""
    operator_stop: bool
    """Ctrl-C or the e-stop key."""
    airborne: bool
    """The vehicle is (or may be) flying: the caller sets it as soon as motors are commanded."""
    link_ok: bool
    """The radio link is up (checked in preflight; in flight the telemetry age covers it)."""
    params_verified: bool
    """The firmware parameters were read back and match (preflight)."""
    position_std_m: float
    """Estimator 1-sigma position uncertainty [m] (preflight)."""
    takeoff_plan_ok: bool
    """The MPC solved the takeoff it would fly from here, planned on the last tick (preflight:
    never start the motors under a planner that cannot solve its first airborne tick)."""
    operator_land: bool = False
    """The operator asked to land now (the first Ctrl-C): land in place, or stop on the
    ground."""
    positioning_age_s: float = 0.0
    """Since the last external position went to the Crazyflie [s] (motion capture as its
    positioning; 0 when it positions itself)."""


class Finding(NamedTuple):
    """One rule that fired: its reason code and the action it asks for."""

    reason: str
    action: SafetyAction


def _ms(seconds: float) -> str:
    return f"{round(seconds * 1000)}ms"


def outside_geofence(pos_m: tuple[float, float, float], config: SafetyConfig) -> bool:
    """Any finite coordinate of ``pos_m`` (world ENU, m) outside the geofence box.

    Non-finite coordinates are not judged here: the non-finite telemetry rule handles them.
    """
    return any(p < lo or p > hi
               for p, lo, hi in zip(pos_m, config.geofence_min_m, config.geofence_max_m,
                                    strict=True))


def findings(inputs: SafetyInputs, config: SafetyConfig, *,
             nonfinite_s: float = 0.0, battery_v: float | None = None) -> tuple[Finding, ...]:
    """Every rule that fires on ``inputs``, most severe first (rule order within a level).
    ``battery_v`` (the monitor's filtered voltage [V]) stands in for ``inputs.battery_v``.

    ``nonfinite_s`` [s] is how long the telemetry has been non-finite (the monitor tracks it):
    non-finite telemetry asks for HOLD at once and LAND_IN_PLACE past telemetry_land_s.
    """
    c = config
    out: list[Finding] = []

    def rule(fired: bool, reason: str, action: SafetyAction) -> None:
        if fired:
            out.append(Finding(reason, action))

    hold, land, stop = SafetyAction.HOLD, SafetyAction.LAND_IN_PLACE, SafetyAction.STOP
    rule(inputs.operator_stop, "operator_stop", SafetyAction.EMERGENCY_STOP)
    rule(inputs.operator_land, "operator_land", land if inputs.airborne else stop)
    if inputs.airborne:
        rule(inputs.tumbled, "tumbled", stop)
        rule(inputs.crashed, "crashed", stop)
        rule(inputs.locked, "locked", stop)
        age = inputs.telemetry_age_s
        rule(not age <= c.telemetry_land_s, f"telemetry_stale_{_ms(c.telemetry_land_s)}", land)
        rule(not age <= c.telemetry_hold_s, f"telemetry_stale_{_ms(c.telemetry_hold_s)}", hold)
        nonfinite = not inputs.telemetry_finite
        rule(nonfinite and nonfinite_s > c.telemetry_land_s,
             f"telemetry_nonfinite_{_ms(c.telemetry_land_s)}", land)
        rule(nonfinite, "telemetry_nonfinite", hold)
        frozen = inputs.telemetry_frozen_s
        rule(frozen > c.telemetry_land_s, f"telemetry_frozen_{_ms(c.telemetry_land_s)}", land)
        rule(frozen > c.frozen_telemetry_s, f"telemetry_frozen_{_ms(c.frozen_telemetry_s)}", hold)
        platform = inputs.platform_age_s
        rule(not platform <= c.platform_land_s, f"platform_stale_{_ms(c.platform_land_s)}", land)
        rule(not platform <= c.platform_hold_s, f"platform_stale_{_ms(c.platform_hold_s)}", hold)
        battery = inputs.battery_v if battery_v is None else battery_v
        rule(battery < c.battery_land_v, "battery_low", land)
        rule(inputs.low_power_flag, "low_power", land)
        rule(outside_geofence(inputs.vehicle_pos_m, c), "geofence", land)
        # A finite but large uncertainty: the positioning stopped (mocap stream, Lighthouse
        # occluded) and the onboard filter dead-reckons; stale telemetry reads as inf and
        # has its own rules.
        std = inputs.position_std_m
        rule(math.isfinite(std) and std > c.max_position_std_m, "position_uncertain", land)
        rule(not inputs.positioning_age_s <= c.positioning_land_s,
             f"positioning_stale_{_ms(c.positioning_land_s)}", land)
        failures = inputs.solver_failures_in_row
        rule(failures >= c.solver_failures_land, f"solver_failures_{c.solver_failures_land}",
             land)
        rule(failures >= c.solver_failures_hold, f"solver_failures_{c.solver_failures_hold}",
             hold)
    return tuple(sorted(out, key=lambda f: -f.action.value))


def most_severe(actions: Iterable[SafetyAction]) -> SafetyAction:
    """The most severe of ``actions`` (NONE if there are none)."""
    return max(actions, key=lambda a: a.value, default=SafetyAction.NONE)


def evaluate(inputs: SafetyInputs, config: SafetyConfig, *,
             nonfinite_s: float = 0.0) -> tuple[SafetyAction, tuple[str, ...]]:
    """The most severe action the rules ask for and the reason codes of every rule that fired
    (most severe first). ``nonfinite_s`` as in :func:`findings`."""
    found = findings(inputs, config, nonfinite_s=nonfinite_s)
    return most_severe(f.action for f in found), tuple(f.reason for f in found)


def preflight_checks(inputs: SafetyInputs, config: SafetyConfig) -> list[str]:
    """Names of the failed preflight checks; empty means ready to take off.

    link (radio up), telemetry (fresh and finite), battery (>= battery_preflight_v),
    estimator_variance (position std <= max_position_std_m), positioning (external positions
    sent within positioning_land_s, where mocap positions the drone), platform_feed (age <=
    platform_hold_s), params_verified, supervisor (not tumbled, crashed or locked), geofence
    (inside the box), takeoff_plan (the MPC solved the takeoff on the last tick). NaN values
    fail their check.
    """
    c = config
    checks = {
        "link": inputs.link_ok,
        "telemetry": inputs.telemetry_finite and inputs.telemetry_age_s <= c.telemetry_hold_s,
        "battery": inputs.battery_v >= c.battery_preflight_v,
        "estimator_variance": inputs.position_std_m <= c.max_position_std_m,
        "positioning": inputs.positioning_age_s <= c.positioning_land_s,
        "platform_feed": inputs.platform_age_s <= c.platform_hold_s,
        "params_verified": inputs.params_verified,
        "supervisor": not (inputs.tumbled or inputs.crashed or inputs.locked),
        "geofence": all(math.isfinite(p) for p in inputs.vehicle_pos_m)
        and not outside_geofence(inputs.vehicle_pos_m, c),
        "takeoff_plan": inputs.takeoff_plan_ok,
    }
    return [name for name, ok in checks.items() if not ok]


PREFLIGHT_HINTS = {
    "link": "the radio link is down",
    "telemetry": "no fresh, finite telemetry from the Crazyflie",
    "battery": "the battery is below the take-off voltage",
    "estimator_variance": "no positioning system: the Crazyflie's own position estimate is "
                          "unknown (fit a Lighthouse or Loco deck, or send motion capture as "
                          "external position)",
    "positioning": "no external position reaches the Crazyflie: the mocap stream sends "
                   "nothing for the drone's body (is it tracked? flightctl fly --mocap-body)",
    "platform_feed": "no platform fix: the bridge accepts nothing from the deck's source "
                     "(flightctl beacon monitor shows what arrives and why it is refused)",
    "params_verified": "the firmware params were not verified",
    "supervisor": "the supervisor reports tumbled, crashed or locked",
    "geofence": "the drone is outside the geofence (or its position is not finite)",
    "takeoff_plan": "the MPC could not plan the take-off",
}
"""What each failing preflight check means for the person at the bench."""


_DEMANDS = {
    SafetyAction.NONE: Demand.NONE,
    SafetyAction.HOLD: Demand.HOLD,
    SafetyAction.LAND_IN_PLACE: Demand.LAND_IN_PLACE,
    SafetyAction.STOP: Demand.STOP,
    SafetyAction.EMERGENCY_STOP: Demand.STOP,
}


def to_demand(action: SafetyAction) -> Demand:
    """The mission demand for a safety action (both stops are a STOP demand)."""
    return _DEMANDS[action]
