"""Telemetry records decoded from the Crazyflie's log blocks, in SI at the link edge.

Fast block (100 Hz, 22 of 26 bytes): ``stateEstimateZ`` x y z [mm], vx vy vz [mm/s], quat
(compressed), rateRoll ratePitch rateYaw [mrad/s; ratePitch in the legacy inverted sign].
Slow block (10 Hz): pm.vbat [V], pm.state, supervisor.info, kalman.varX/Y/Z [m^2].
Frames: world ENU positions/velocities, body FLU rates, quaternion [w, x, y, z] body -> world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightctl.link.quatcompress import decompress

FAST_VARIABLES = ("stateEstimateZ.x", "stateEstimateZ.y", "stateEstimateZ.z",
                  "stateEstimateZ.vx", "stateEstimateZ.vy", "stateEstimateZ.vz",
                  "stateEstimateZ.quat", "stateEstimateZ.rateRoll", "stateEstimateZ.ratePitch",
                  "stateEstimateZ.rateYaw")
SLOW_VARIABLES = ("pm.vbat", "pm.state", "supervisor.info", "kalman.varX", "kalman.varY",
                  "kalman.varZ")
PM_LOW_POWER = 3
SUPERVISOR_BITS = {"can_be_armed": 0, "armed": 1, "auto_arm": 2, "can_fly": 3, "flying": 4,
                   "tumbled": 5, "locked": 6, "crashed": 7}


@dataclass(frozen=True)
class StateSample:
    """One fast-block sample. ``fw_ms`` is the firmware clock; ``rx_s`` the ground clock."""

    fw_ms: int
    rx_s: float
    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    rates: tuple[float, float, float]

    @property
    def euler(self) -> tuple[float, float, float]:
        """ZYX roll, pitch, yaw [rad] of the body FLU frame in world ENU."""
        w, x, y, z = self.quat
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return roll, pitch, yaw

    def finite(self) -> bool:
        return all(math.isfinite(v) for v in (*self.pos, *self.vel, *self.quat, *self.rates))


@dataclass(frozen=True)
class HealthSample:
    fw_ms: int
    rx_s: float
    vbat_v: float
    pm_state: int
    supervisor_info: int
    position_var_m2: tuple[float, float, float]

    def bit(self, name: str) -> bool:
        return bool(self.supervisor_info >> SUPERVISOR_BITS[name] & 1)

    @property
    def position_std_m(self) -> float:
        return math.sqrt(max(0.0, max(self.position_var_m2)))


def decode_state(fw_ms: int, rx_s: float, d: dict[str, float]) -> StateSample:
    """Fast block -> SI (the only place mm, mrad/s and the legacy pitch sign are undone)."""
    qx, qy, qz, qw = decompress(int(d["stateEstimateZ.quat"]))
    return StateSample(
        fw_ms, rx_s,
        (d["stateEstimateZ.x"] / 1e3, d["stateEstimateZ.y"] / 1e3, d["stateEstimateZ.z"] / 1e3),
        (d["stateEstimateZ.vx"] / 1e3, d["stateEstimateZ.vy"] / 1e3,
         d["stateEstimateZ.vz"] / 1e3),
        (qw, qx, qy, qz),
        (d["stateEstimateZ.rateRoll"] / 1e3, -d["stateEstimateZ.ratePitch"] / 1e3,
         d["stateEstimateZ.rateYaw"] / 1e3))


def decode_health(fw_ms: int, rx_s: float, d: dict[str, float]) -> HealthSample:
    return HealthSample(fw_ms, rx_s, float(d["pm.vbat"]), int(d["pm.state"]),
                        int(d["supervisor.info"]),
                        (float(d["kalman.varX"]), float(d["kalman.varY"]),
                         float(d["kalman.varZ"])))
