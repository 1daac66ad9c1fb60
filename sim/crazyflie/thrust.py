"""The thrust model of a Crazyflie 2.x with 2.1+ propellers: how a motor command becomes a
PWM duty (battery compensation, in the firmware) and how a duty becomes thrust (the motor and
propeller, in the plant).

Motor and propeller, measured by Bitcraze on a thrust stand: the static thrust of one rotor is
a cubic in the motor voltage v_m = duty x v_battery,

    f(v_m) = c0 + c1 v_m + c2 v_m^2 + c3 v_m^3        [N, v_m in V]

Battery compensation (``CONFIG_ENABLE_THRUST_BAT_COMPENSATED``, on in cf2_defconfig): a motor
command c in 0..65535 asks for f* = c / 65535 x F_MAX; below F_MIN (where the cubic stops
being invertible) the motor is off; otherwise the duty is the one that gives f* at the
low-passed supply voltage v_s:

    duty = f^-1(f*) / v_s,    v_s <- v_s + 0.01 (v_battery - v_s)   (per 1 ms step)

so thrust is linear in the command whatever the charge. Without compensation the command is
the duty itself: duty = c / 65535.
"""

from __future__ import annotations

import enum
import math

C0, C1, C2, C3 = (-0.02476537915958403, 0.06523793527519485, -0.026792504967750107,
                  0.006776789303971145)
F_MIN_N = 0.012817578393224994
F_MAX_N = 0.12
PWM_MAX = 65535
SUPPLY_FILTER = 0.01
SUPPLY_MIN_V = 2.0


class ThrustModel(enum.Enum):
    """How the firmware turns a motor command into a duty (a compile-time choice)."""

    COMPENSATED = "compensated"
    RAW = "raw"


def rotor_thrust_n(duty: float, battery_v: float) -> float:
    """Static thrust of one rotor [N] at PWM ``duty`` in [0, 1] (module docstring)."""
    v = max(0.0, min(1.0, duty)) * battery_v
    return max(0.0, C0 + v * (C1 + v * (C2 + v * C3)))


def motor_voltage_for(thrust_n: float) -> float:
    """f^-1: the motor voltage whose static thrust is ``thrust_n`` (>= F_MIN_N), the one real
    root of the cubic, by Cardano on the depressed cubic t^3 + P t + Q = 0, v = t - c2/(3 c3)."""
    a, b, c, d = C3, C2, C1, C0 - thrust_n
    p = (3 * a * c - b * b) / (3 * a * a)
    q = (2 * b ** 3 - 9 * a * b * c + 27 * a * a * d) / (27 * a ** 3)
    disc = q * q / 4 + p ** 3 / 27
    s = math.sqrt(max(disc, 0.0))
    t = math.copysign(abs(-q / 2 + s) ** (1 / 3), -q / 2 + s) \
        + math.copysign(abs(-q / 2 - s) ** (1 / 3), -q / 2 - s)
    return t - b / (3 * a)


def compensate(command: float, supply_v: float) -> float:
    """motorsCompensateBatteryVoltage: command 0..65535 -> duty x 65535 (float)."""
    if supply_v < SUPPLY_MIN_V:
        return 0.0
    thrust = command / PWM_MAX * F_MAX_N
    if thrust < F_MIN_N:
        return 0.0
    return PWM_MAX * motor_voltage_for(thrust) / supply_v


class BatteryCompensation:
    """The stabilizer's per-step compensation with its low-passed supply voltage."""

    def __init__(self, model: ThrustModel = ThrustModel.COMPENSATED) -> None:
        self.model = model
        self.supply_v = 4.2

    def apply(self, motors: tuple[int, int, int, int], battery_v: float
              ) -> tuple[int, int, int, int]:
        self.supply_v += SUPPLY_FILTER * (battery_v - self.supply_v)
        if self.model == ThrustModel.RAW:
            return motors
        v = self.supply_v
        return tuple(int(compensate(m, v)) for m in motors)  # type: ignore[return-value]
