"""Safety: pure rules from vehicle health to an action, a latching monitor, a final override.

Nothing here touches sockets, threads or clocks: loop time comes in with the inputs.
"""

from flightctl.safety.config import SafetyConfig
from flightctl.safety.monitor import SafetyEvent, SafetyMonitor
from flightctl.safety.override import AttitudeCommand, override_attitude_setpoint
from flightctl.safety.rules import (
    Finding,
    SafetyAction,
    SafetyInputs,
    evaluate,
    findings,
    most_severe,
    outside_geofence,
    preflight_checks,
    to_demand,
)

__all__ = [
    "AttitudeCommand",
    "Finding",
    "SafetyAction",
    "SafetyConfig",
    "SafetyEvent",
    "SafetyInputs",
    "SafetyMonitor",
    "evaluate",
    "findings",
    "most_severe",
    "outside_geofence",
    "override_attitude_setpoint",
    "preflight_checks",
    "to_demand",
]
