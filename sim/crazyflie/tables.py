"""The simulated firmware's parameter table with the CF2 defaults (platform_defaults_cf2.h)
and the real firmware's types and persistence flags (PARAM_PERSISTENT)."""

from __future__ import annotations

from sim.crazyflie.extpos import EXT_POS_STD_M, EXT_QUAT_STD
from sim.crazyflie.toc import Param

_PID_RATE = {"roll": (250.0, 500.0, 2.5), "pitch": (250.0, 500.0, 2.5), "yaw": (120.0, 16.7, 0.0)}
_PID_ATTITUDE = {"roll": (6.0, 3.0, 0.0), "pitch": (6.0, 3.0, 0.0), "yaw": (6.0, 1.0, 0.35)}
_VEL = {"x": (25.0, 1.0, 0.0), "y": (25.0, 1.0, 0.0), "z": (25.0, 15.0, 0.0)}
_POS = {"x": (2.0, 0.0, 0.0), "y": (2.0, 0.0, 0.0), "z": (2.0, 0.5, 0.0)}


DECKS = {"lighthouse": ("bcLighthouse4",), "loco": ("bcLoco", "bcDWM1000"),
         "flow2": ("bcFlow2",), "zranger2": ("bcZRanger2",), "multiranger": ("bcMultiranger",),
         "usd": ("bcUSD",), "ledring": ("bcLedRing",), "ai": ("bcAI",)}
"""The decks ``--decks`` can attach and the ``deck.*`` params each sets to 1 (the firmware's
deck drivers: PARAM_UINT8 | PARAM_RONLY, nonzero when attached)."""
DECK_PARAMS = ("bcAI", "bcActiveMarker", "bcDWM1000", "bcFlow", "bcFlow2", "bcLedRing",
               "bcLighthouse4", "bcLoco", "bcMultiranger", "bcOA", "bcUSD", "bcZRanger",
               "bcZRanger2")


def deck_params(decks: tuple[str, ...]) -> list[Param]:
    """``deck.*``: every deck driver of a cf2_defconfig build, 1 for the attached ones."""
    unknown = [d for d in decks if d not in DECKS]
    if unknown:
        raise ValueError(f"unknown deck {unknown[0]!r}: one of {', '.join(DECKS)}")
    on = {name for d in decks for name in DECKS[d]}
    return [Param("deck", name, "u8", 1.0 if name in on else 0.0, read_only=True)
            for name in DECK_PARAMS]


def default_params(decks: tuple[str, ...] = ("lighthouse",)) -> list[Param]:
    """Every parameter the SITL exposes, in TOC order (grouped), with ``decks`` attached."""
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
        # led_ring12.c (the effects a LED-ring deck shows; cflib's persistent_params example
        # stores ring.effect)
        Param("ring", "effect", "u8", 6, persistent=True),
        Param("ring", "neffect", "u8", 20, read_only=True),
        Param("ring", "solidRed", "u8", 20, persistent=True),
        Param("ring", "solidGreen", "u8", 20, persistent=True),
        Param("ring", "solidBlue", "u8", 20, persistent=True),
        Param("ring", "headlightEnable", "u8", 0),
        Param("ring", "fadeColor", "u32", 0, persistent=True),
        Param("ring", "fadeTime", "float", 0.5, persistent=True),
        *deck_params(decks),
        # led.c (cflib's swarm examples blink with it) and system.c, sysload.c, storage.c
        # health.c (cfclient's Console tab sets these to ask for a dump or a test)
        Param("led", "bitmask", "u8", 0),
        Param("system", "selftestPassed", "i8", 1, read_only=True),
        Param("system", "taskDump", "u8", 0),
        Param("system", "assertInfo", "u8", 0),
        Param("system", "storageStats", "u8", 0),
        Param("health", "startPropTest", "u8", 0),
        Param("health", "startBatTest", "u8", 0),
        # sensors_mpu9250_lps25h.c: a CF2.0's magnetometer and barometer (cfclient's Flight
        # tab lists them)
        Param("imu_sensors", "AK8963", "u8", 1, read_only=True),
        Param("imu_sensors", "LPS25H", "u8", 1, read_only=True),
        Param("firmware", "revision0", "u32", 0x5117E000, read_only=True),
        Param("firmware", "modified", "u8", 0, read_only=True),
        Param("cpu", "flash", "u16", 1024, read_only=True),
    ]
    return out
