"""Unit conversions at the link edge (the firmware's thrust scale)."""

from __future__ import annotations

from flightctl.vehicle import LEGACY_THRUST_MAX, Vehicle

THRUST_MAX = LEGACY_THRUST_MAX


def thrust_command(vehicle: Vehicle, thrust_n: float) -> int:
    """Collective thrust [N] -> legacy thrust 0..60000 by the firmware's thrust map
    (:meth:`flightctl.vehicle.Vehicle.command_for_collective`); the legacy mixer adds the
    attitude terms around it."""
    if not thrust_n > 0:
        return 0
    return int(max(0, min(THRUST_MAX, round(vehicle.command_for_collective(thrust_n)))))
