"""The simulated firmware's parameter table with the CF2 defaults (platform_defaults_cf2.h)
and the real firmware's types and persistence flags (PARAM_PERSISTENT)."""

from __future__ import annotations

from sim.crazyflie.extpos import EXT_POS_STD_M, EXT_QUAT_STD
from sim.crazyflie.toc import Param

_PID_RATE = {"roll": (250.0, 500.0, 2.5), "pitch": (250.0, 500.0, 2.5), "yaw": (120.0, 16.7, 0.0)}
_PID_ATTITUDE = {"roll": (6.0, 3.0, 0.0), "pitch": (6.0, 3.0, 0.0), "yaw": (6.0, 1.0, 0.35)}
_VEL = {"x": (25.0, 1.0, 0.0), "y": (25.0, 1.0, 0.0), "z": (25.0, 15.0, 0.0)}
_POS = {"x": (2.0, 0.0, 0.0), "y": (2.0, 0.0, 0.0), "z": (2.0, 0.5, 0.0)}


def default_params() -> list[Param]:
    """Every parameter the SITL exposes, in TOC order (grouped)."""
    out: list[Param] = []
    for group, table in (("pid_rate", _PID_RATE), ("pid_attitude", _PID_ATTITUDE)):
        for axis, gains in table.items():
            for suffix, value in zip(("kp", "ki", "kd"), gains, strict=True):
                out.append(Param(group, f"{axis}_{suffix}", "float", value, persistent=True))
    for axis, gains in _VEL.items():
        for suffix, value in zip(("Kp", "Ki", "Kd"), gains, strict=True):
            out.append(Param("velCtlPid", f"v{axis}{suffix}", "float", value, persistent=True))
    for axis, gains in _POS.items():
        for suffix, value in zip(("Kp", "Ki", "Kd"), gains, strict=True):
            out.append(Param("posCtlPid", f"{axis}{suffix}", "float", value, persistent=True))
    out += [
        Param("posCtlPid", "thrustBase", "u16", 36000, persistent=True),
        Param("posCtlPid", "thrustMin", "u16", 20000, persistent=True),
        # PARAM_ADD_CORE without PARAM_PERSISTENT in stabilizer.c, as on a real Crazyflie.
        Param("stabilizer", "controller", "u8", 1),
        Param("stabilizer", "estimator", "u8", 2),
        Param("stabilizer", "stop", "u8", 0),
        Param("supervisor", "tmblChckEn", "u8", 1, persistent=True),
        Param("flightmode", "stabModeRoll", "u8", 1),
        Param("flightmode", "stabModePitch", "u8", 1),
        Param("flightmode", "stabModeYaw", "u8", 0),
        Param("motorPowerSet", "enable", "u8", 0),
        Param("motorPowerSet", "m1", "u16", 0),
        Param("motorPowerSet", "m2", "u16", 0),
        Param("motorPowerSet", "m3", "u16", 0),
        Param("motorPowerSet", "m4", "u16", 0),
        Param("commander", "enHighLevel", "u8", 0),
        # crtp_localization_service.c and estimator_kalman.c: PARAM_ADD, not persistent.
        Param("locSrv", "extPosStdDev", "float", EXT_POS_STD_M),
        Param("locSrv", "extQuatStdDev", "float", EXT_QUAT_STD),
        Param("kalman", "resetEstimation", "u8", 0),
        Param("firmware", "revision0", "u32", 0x5117E000, read_only=True),
        Param("firmware", "modified", "u8", 0, read_only=True),
        Param("cpu", "flash", "u16", 1024, read_only=True),
    ]
    return out
