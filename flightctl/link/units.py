"""Unit conversions at the link edge (the firmware's thrust scale)."""

from __future__ import annotations

from flightctl.vehicle import Vehicle

THRUST_MAX = 60000


def thrust_command(vehicle: Vehicle, thrust_n: float) -> int:
    """Collective thrust [N] -> legacy thrust 0..60000: u = f^-1(T / 4) per motor, times the
    PWM range (the legacy mixer adds the attitude terms around it)."""
    if not thrust_n > 0:
        return 0
    u = float(vehicle.command_for_thrust(thrust_n / 4.0))
    return int(max(0, min(THRUST_MAX, round(u * vehicle.pwm_max))))
