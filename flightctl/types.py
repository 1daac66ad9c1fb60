"""Frozen records passed between the flight loop's stages. SI units; world ENU, body FLU."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VehicleObservation:
    """The latest vehicle telemetry as the loop sees it.

    ``state``: the 12-state vector in the model layout (x y z [m], vx vy vz [m/s], ZYX roll
    pitch yaw [rad], body rates p q r [rad/s]). ``sample_t_s``: loop-clock time the sample
    describes (reception time minus the estimated downlink delay). ``seq`` increases with
    every new sample, so a repeated ``seq`` means nothing new arrived.
    """

    seq: int
    sample_t_s: float
    state: np.ndarray
    finite: bool
    vbat_v: float = float("nan")
    low_power: bool = False
    flying: bool = False
    tumbled: bool = False
    crashed: bool = False
    locked: bool = False
    position_std_m: float = 0.0
    uplink_delay_s: float = 0.0
    """How long a setpoint sent now takes to reach the vehicle [s]."""


@dataclass(frozen=True)
class PlatformFix:
    """One platform (deck) fix: deck surface centre [m] and velocity [m/s], world ENU.
    ``landing_ok``: the source's quality allows a landing on it (a GPS fix: RTK fixed);
    ``sigma_m``: the horizontal accuracy the source reported [m], if any."""

    seq: int
    t_s: float
    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    landing_ok: bool = True
    sigma_m: float | None = None


class CommandKind(enum.Enum):
    STOP = "stop"                 # motors off (a stop setpoint)
    MOTORS = "motors"             # normalised motor commands m1..m4 (lock-step only)
    ATTITUDE = "attitude"         # roll, pitch, yaw rate, collective thrust (radio)
    EMERGENCY_STOP = "estop"      # supervisor emergency stop (latching)


@dataclass(frozen=True)
class Command:
    """The setpoint leaving the loop. Angles ZYX [rad] (positive pitch = nose down), yaw rate
    counter-clockwise positive [rad/s], thrust collective [N]."""

    kind: CommandKind
    motors: tuple[float, float, float, float] | None = None
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rate_rads: float = 0.0
    thrust_n: float = 0.0


STOP_COMMAND = Command(CommandKind.STOP)
