"""Setpoint decoding (crtp_commander_rpyt.c, crtp_commander_generic.c) into SI setpoints.

The wire carries degrees, cflib's inverted legacy pitch and the legacy yaw sign; this module is
the simulated firmware's edge, and everything it returns is SI with angles as ZYX Euler angles
of the body FLU frame in the world ENU frame (positive pitch = nose down = +x acceleration,
positive yaw rate = counter-clockwise seen from above).
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

from flightctl.link.quatcompress import decompress

RPYT_FMT = "<fffH"
THRUST_MAX = 60000
THRUST_MIN_ACCEPTED = 1000


class Mode(enum.Enum):
    STOP = "stop"                   # motors off
    ATTITUDE = "attitude"           # roll/pitch angle (or rate), yaw rate, raw thrust
    VELOCITY_WORLD = "velocity"     # world velocity, yaw rate; onboard position controller
    HOVER = "hover"                 # body-frame xy velocity, absolute height, yaw rate
    POSITION = "position"           # world position and absolute yaw


@dataclass(frozen=True)
class Setpoint:
    """One decoded setpoint. Units: rad, rad/s, m, m/s; ``thrust`` in firmware units
    (0..60000, the PWM-ratio scale of the legacy mixer)."""

    mode: Mode
    roll: float = 0.0
    pitch: float = 0.0
    yaw_rate: float = 0.0
    thrust: float = 0.0
    roll_is_rate: bool = False
    pitch_is_rate: bool = False
    yaw_is_rate: bool = True
    yaw: float = 0.0
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel: tuple[float, float, float] = (0.0, 0.0, 0.0)


STOP = Setpoint(Mode.STOP)


class CommanderError(ValueError):
    """A commander packet that cannot be decoded; the reason names the packet type."""


def _finite(*values: float) -> None:
    if not all(math.isfinite(v) for v in values):
        raise CommanderError("non-finite value in setpoint")


def decode_rpyt(data: bytes, roll_angle: bool, pitch_angle: bool, yaw_angle: bool) -> Setpoint:
    """Legacy RPYT ``<fffH``: roll, pitch (cflib sends -pitch), yaw rate (the firmware negates
    it), thrust. ``*_angle`` are the flightmode.stabMode* params (1 ANGLE, 0 RATE)."""
    if len(data) != struct.calcsize(RPYT_FMT):
        raise CommanderError(f"RPYT packet of {len(data)} bytes, expected 14")
    roll, pitch, yaw, thrust = struct.unpack(RPYT_FMT, data)
    _finite(roll, pitch, yaw)
    thrust_f = 0.0 if thrust < THRUST_MIN_ACCEPTED else float(min(thrust, THRUST_MAX))
    return Setpoint(Mode.ATTITUDE, roll=math.radians(roll), pitch=math.radians(-pitch),
                    yaw_rate=math.radians(-yaw), thrust=thrust_f, roll_is_rate=not roll_angle,
                    pitch_is_rate=not pitch_angle, yaw_is_rate=not yaw_angle)


GENERIC_STOP, VELOCITY_WORLD, POSITION, HOVER, FULL_STATE = 0, 8, 7, 10, 6
FULL_STATE_BYTES = 28


def _full_state(body: bytes) -> Setpoint:
    """crtp_commander_generic.c's fullStateDecoder: position [mm], velocity [mm/s] and
    acceleration [mm/s^2] as int16, the attitude as a compressed quaternion, body rates
    [mrad/s]. The PID controller flies it as a position setpoint (its position loop replaces
    the velocity with its own target, as position_controller_pid.c does) with the
    quaternion's yaw; the acceleration and rates it does not use."""
    if len(body) != FULL_STATE_BYTES:
        raise CommanderError(f"full-state setpoint: {len(body)} bytes, expected "
                             f"{FULL_STATE_BYTES}")
    x, y, z, vx, vy, vz, _, _, _, quat, _, _, _ = struct.unpack("<hhhhhhhhhIhhh", body)
    qx, qy, qz, qw = decompress(quat)
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return Setpoint(Mode.POSITION, pos=(x / 1000.0, y / 1000.0, z / 1000.0),
                    vel=(vx / 1000.0, vy / 1000.0, vz / 1000.0), yaw=yaw, yaw_is_rate=False)


def decode_generic(data: bytes) -> Setpoint:
    """Generic setpoint ``[type, payload]`` for the types the SITL implements."""
    if not data:
        raise CommanderError("empty generic setpoint")
    kind, body = data[0], data[1:]
    if kind == GENERIC_STOP:
        return STOP
    if kind == FULL_STATE:
        return _full_state(body)
    if kind not in (VELOCITY_WORLD, POSITION, HOVER):
        raise CommanderError(f"generic setpoint type {kind} is not simulated")
    if len(body) != 16:
        raise CommanderError(f"generic setpoint type {kind}: {len(body)} bytes, expected 16")
    a, b, c, d = struct.unpack("<ffff", body)
    _finite(a, b, c, d)
    if kind == VELOCITY_WORLD:
        return Setpoint(Mode.VELOCITY_WORLD, vel=(a, b, c), yaw_rate=math.radians(d))
    if kind == HOVER:
        return Setpoint(Mode.HOVER, vel=(a, b, 0.0), yaw_rate=math.radians(c), pos=(0.0, 0.0, d))
    return Setpoint(Mode.POSITION, pos=(a, b, c), yaw=math.radians(d), yaw_is_rate=False)
