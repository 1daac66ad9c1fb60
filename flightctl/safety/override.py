"""The last word on an attitude setpoint before it is sent: it may only take authority away."""

from __future__ import annotations

import math
from typing import NamedTuple

from flightctl.safety.config import SafetyConfig
from flightctl.safety.rules import SafetyAction


class AttitudeCommand(NamedTuple):
    """An attitude setpoint (body roll/pitch [rad], yaw rate [rad/s], collective thrust [N])
    and whether the override changed anything."""

    roll_rad: float
    pitch_rad: float
    yaw_rate_rads: float
    thrust_n: float
    changed: bool


def override_attitude_setpoint(roll_rad: float, pitch_rad: float, yaw_rate_rads: float,
                               thrust_n: float, action: SafetyAction, config: SafetyConfig,
                               *, fallback_thrust_n: float = 0.0) -> AttitudeCommand:
    """The setpoint to send, never with more tilt or thrust than the one given.

    STOP and EMERGENCY_STOP: everything zero (motors off). Otherwise a non-finite roll, pitch or
    yaw rate gives a level attitude with zero yaw rate; a finite tilt whose (roll, pitch) norm
    exceeds ``max_tilt_rad`` is scaled back along its direction (the norm bounds the true tilt
    acos(cos roll cos pitch) from above); negative thrust becomes 0 and a non-finite thrust
    becomes ``fallback_thrust_n`` (the caller's hover thrust; 0 = motors off; itself clamped to
    be finite and >= 0). A setpoint inside the limits passes through unchanged.
    """
    given = (roll_rad, pitch_rad, yaw_rate_rads, thrust_n)
    if action in (SafetyAction.STOP, SafetyAction.EMERGENCY_STOP):
        out = (0.0, 0.0, 0.0, 0.0)
    else:
        roll, pitch, yaw_rate = roll_rad, pitch_rad, yaw_rate_rads
        if not all(math.isfinite(v) for v in (roll, pitch, yaw_rate)):
            roll, pitch, yaw_rate = 0.0, 0.0, 0.0
        tilt = math.hypot(roll, pitch)
        if tilt > config.max_tilt_rad:
            scale = config.max_tilt_rad / tilt
            roll, pitch = roll * scale, pitch * scale
        if math.isfinite(thrust_n):
            thrust = max(0.0, thrust_n)
        else:
            fallback = fallback_thrust_n
            thrust = fallback if math.isfinite(fallback) and fallback > 0.0 else 0.0
        out = (roll, pitch, yaw_rate, thrust)
    changed = any(not math.isfinite(g) or g != o for g, o in zip(given, out, strict=True))
    return AttitudeCommand(*out, changed=changed)
