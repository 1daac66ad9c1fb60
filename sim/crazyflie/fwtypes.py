"""The firmware's own setpoint and state units (stabilizer_types.h), and the map from the SI
setpoints the commander decodes.

Inside the firmware's PID controller angles are degrees; pitch is the legacy nose-up-positive
angle p_fw = -p (p the ZYX pitch of body FLU, nose down positive), and the rate loop sees the
legacy pitch rate -q. Roll, yaw and their rates keep the FLU/ENU signs (yaw counter-clockwise
seen from above). Thrust is the legacy 0..60000 scale.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from sim.crazyflie.commander import Mode, Setpoint


class AxisMode(enum.IntEnum):
    """``stab_mode_t``: what a setpoint axis commands."""

    DISABLE = 0
    ABS = 1
    VELOCITY = 2


@dataclass(frozen=True)
class FwModes:
    """``setpoint_t.mode``: one AxisMode per axis (quat stays disabled)."""

    x: AxisMode = AxisMode.DISABLE
    y: AxisMode = AxisMode.DISABLE
    z: AxisMode = AxisMode.DISABLE
    roll: AxisMode = AxisMode.DISABLE
    pitch: AxisMode = AxisMode.DISABLE
    yaw: AxisMode = AxisMode.DISABLE


@dataclass(frozen=True)
class FwSetpoint:
    """A setpoint in firmware units: attitude [deg] (legacy pitch), attitude rate [deg/s],
    thrust 0..60000, position [m] and velocity [m/s] world ENU."""

    modes: FwModes = FwModes()
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    roll_rate: float = 0.0
    pitch_rate: float = 0.0
    yaw_rate: float = 0.0
    thrust: float = 0.0
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel: tuple[float, float, float] = (0.0, 0.0, 0.0)


NULL_SETPOINT = FwSetpoint()
"""What the commander and supervisor hand the controller when the motors must stop: every
mode disabled and thrust 0 (``nullSetpoint``)."""


def level_out(sp: FwSetpoint) -> FwSetpoint:
    """The supervisor's WarningLevelOut override: x and y off, roll and pitch held at 0,
    yaw rate 0, z (and thrust) left as they were."""
    m = sp.modes
    return FwSetpoint(FwModes(AxisMode.DISABLE, AxisMode.DISABLE, m.z, AxisMode.ABS, AxisMode.ABS,
                              AxisMode.VELOCITY), 0.0, 0.0, sp.yaw, sp.roll_rate,
                      sp.pitch_rate, 0.0, sp.thrust, sp.pos, sp.vel)


def to_firmware(sp: Setpoint) -> FwSetpoint:
    """The setpoint the firmware's commander would have built from the same packet."""
    if sp.mode == Mode.STOP:
        return NULL_SETPOINT
    if sp.mode == Mode.ATTITUDE:
        roll_mode = AxisMode.VELOCITY if sp.roll_is_rate else AxisMode.ABS
        pitch_mode = AxisMode.VELOCITY if sp.pitch_is_rate else AxisMode.ABS
        yaw_mode = AxisMode.VELOCITY if sp.yaw_is_rate else AxisMode.ABS
        roll_deg, pitch_fw = math.degrees(sp.roll), -math.degrees(sp.pitch)
        return FwSetpoint(FwModes(roll=roll_mode, pitch=pitch_mode, yaw=yaw_mode),
                          roll=0.0 if sp.roll_is_rate else roll_deg,
                          pitch=0.0 if sp.pitch_is_rate else pitch_fw,
                          roll_rate=roll_deg if sp.roll_is_rate else 0.0,
                          pitch_rate=pitch_fw if sp.pitch_is_rate else 0.0,
                          yaw_rate=math.degrees(sp.yaw_rate), thrust=sp.thrust)
    yaw_rate = math.degrees(sp.yaw_rate)
    if sp.mode == Mode.VELOCITY_WORLD:
        v = AxisMode.VELOCITY
        return FwSetpoint(FwModes(v, v, v, AxisMode.DISABLE, AxisMode.DISABLE, v),
                          yaw_rate=yaw_rate, vel=sp.vel)
    if sp.mode == Mode.HOVER:
        v = AxisMode.VELOCITY
        return FwSetpoint(FwModes(v, v, AxisMode.ABS, AxisMode.DISABLE, AxisMode.DISABLE, v),
                          yaw_rate=yaw_rate, pos=sp.pos, vel=sp.vel)
    a = AxisMode.ABS
    return FwSetpoint(FwModes(a, a, a, AxisMode.DISABLE, AxisMode.DISABLE, a),
                      yaw=math.degrees(sp.yaw), pos=sp.pos)


@dataclass(frozen=True)
class FwState:
    """What the controller reads of the estimate and the IMU, in firmware units: attitude
    [deg] (legacy pitch), position [m] and velocity [m/s] world ENU, and the filtered gyro
    [deg/s] of body FLU as ``sensorData_t.gyro`` carries it (pitch rate not negated)."""

    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro: tuple[float, float, float] = (0.0, 0.0, 0.0)


def fw_state(euler_rad: tuple[float, float, float], gyro_rad_s: tuple[float, float, float],
             pos: tuple[float, float, float], vel: tuple[float, float, float]) -> FwState:
    """FwState from SI: ZYX Euler angles of body FLU [rad] and body rates [rad/s]."""
    r, p, y = euler_rad
    return FwState(math.degrees(r), -math.degrees(p), math.degrees(y), pos, vel,
                   (math.degrees(gyro_rad_s[0]), math.degrees(gyro_rad_s[1]),
                    math.degrees(gyro_rad_s[2])))
