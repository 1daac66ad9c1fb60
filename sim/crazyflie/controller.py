"""Onboard control as the firmware's PID controller runs it (controller_pid.c and friends).

Rates: attitude and rate loops at 500 Hz, position/velocity loop at 100 Hz. Gains are read from
the parameter table (``pid_attitude.*``, ``pid_rate.*``, ``velCtlPid.*``, ``posCtlPid.*``), so
a param write takes effect at the next reload. The firmware's gains are defined in degrees, so
the loops work in degrees internally; angles are ZYX of body FLU in world ENU (nose-down pitch
positive, counter-clockwise yaw positive). Each PID is

    u = kp e + ki sat(integral e dt, +-ilimit) + kd d(e)/dt     (derivative low-pass filtered)

The legacy mixer (power_distribution_quadrotor.c), with the firmware's nose-up pitch p_fw = -p
and its yaw sign y_fw = -y, r = roll/2, p = p_fw/2:

    m1 = T - r + p + y_fw,  m2 = T - r - p - y_fw,  m3 = T + r - p + y_fw,  m4 = T + r + p - y_fw

followed by the capping that subtracts any excess over 65535 from all four motors.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from sim.crazyflie.commander import Mode, Setpoint

ATTITUDE_DT = 1.0 / 500.0
POSITION_DT = 1.0 / 100.0
PWM_MAX = 65535
CONTROL_LIMIT = 32767.0
RP_LIMIT_DEG = 20.0
VEL_MAX_MPS = 1.0
THRUST_SCALE = 1000.0
# Integral limits of platform_defaults_cf2.h (compile-time constants, not params).
ATTITUDE_ILIMIT = {"roll": 20.0, "pitch": 20.0, "yaw": 360.0}
RATE_ILIMIT = {"roll": 33.3, "pitch": 33.3, "yaw": 166.7}


class Pid:
    """One PID channel (see the module docstring)."""

    def __init__(self, dt: float, d_cutoff_hz: float = 30.0) -> None:
        self.dt = dt
        self.kp = self.ki = self.kd = 0.0
        self.ilimit = math.inf
        self.integral = 0.0
        self.prev_error = 0.0
        self.d_filtered = 0.0
        rc = 1.0 / (2 * math.pi * d_cutoff_hz)
        self._alpha = dt / (rc + dt)

    def set_gains(self, kp: float, ki: float, kd: float, ilimit: float) -> None:
        self.kp, self.ki, self.kd, self.ilimit = kp, ki, kd, ilimit

    def reset(self) -> None:
        self.integral = self.prev_error = self.d_filtered = 0.0

    def update(self, error: float) -> float:
        self.integral = max(-self.ilimit, min(self.ilimit, self.integral + error * self.dt))
        d = (error - self.prev_error) / self.dt
        self.prev_error = error
        self.d_filtered += self._alpha * (d - self.d_filtered)
        return self.kp * error + self.ki * self.integral + self.kd * self.d_filtered


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


@dataclass
class ControlOutput:
    """Mixer inputs in firmware units: thrust 0..60000, roll/pitch/yaw commands +-32767."""

    thrust: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0


class PidController:
    """Cascaded position -> velocity -> attitude -> rate PID controller."""

    def __init__(self, param: Callable[[str], float]) -> None:
        self.param = param
        a = ATTITUDE_DT
        self.att = {k: Pid(a) for k in ("roll", "pitch", "yaw")}
        self.rate = {k: Pid(a) for k in ("roll", "pitch", "yaw")}
        self.vel = {k: Pid(POSITION_DT) for k in ("x", "y", "z")}
        self.pos = {k: Pid(POSITION_DT) for k in ("x", "y", "z")}
        self.yaw_desired_deg = 0.0
        self.attitude_desired = (0.0, 0.0)  # roll, pitch [deg] from the position loop
        self.thrust_from_position = 0.0
        self.out = ControlOutput()
        self.reload()

    def reload(self) -> None:
        p = self.param
        for axis in ("roll", "pitch", "yaw"):
            self.att[axis].set_gains(p(f"pid_attitude.{axis}_kp"), p(f"pid_attitude.{axis}_ki"),
                                     p(f"pid_attitude.{axis}_kd"), ATTITUDE_ILIMIT[axis])
            self.rate[axis].set_gains(p(f"pid_rate.{axis}_kp"), p(f"pid_rate.{axis}_ki"),
                                      p(f"pid_rate.{axis}_kd"), RATE_ILIMIT[axis])
        for axis in ("x", "y", "z"):
            self.vel[axis].set_gains(p(f"velCtlPid.v{axis}Kp"), p(f"velCtlPid.v{axis}Ki"),
                                     p(f"velCtlPid.v{axis}Kd"), 5000.0)
            self.pos[axis].set_gains(p(f"posCtlPid.{axis}Kp"), p(f"posCtlPid.{axis}Ki"),
                                     p(f"posCtlPid.{axis}Kd"), 5000.0)

    def reset(self) -> None:
        for pid in (*self.att.values(), *self.rate.values(), *self.vel.values(),
                    *self.pos.values()):
            pid.reset()

    def position_step(self, sp: Setpoint, pos: tuple[float, float, float],
                      vel: tuple[float, float, float], yaw_rad: float) -> None:
        """100 Hz: position -> velocity -> (roll, pitch) [deg] and thrust, for the generic
        setpoint modes (velocity-world, hover, position)."""
        cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
        if sp.mode == Mode.POSITION:
            vx = self._limit(self.pos["x"].update(sp.pos[0] - pos[0]), VEL_MAX_MPS)
            vy = self._limit(self.pos["y"].update(sp.pos[1] - pos[1]), VEL_MAX_MPS)
            vz = self._limit(self.pos["z"].update(sp.pos[2] - pos[2]), VEL_MAX_MPS)
        elif sp.mode == Mode.HOVER:
            vx = cy * sp.vel[0] - sy * sp.vel[1]
            vy = sy * sp.vel[0] + cy * sp.vel[1]
            vz = self._limit(self.pos["z"].update(sp.pos[2] - pos[2]), VEL_MAX_MPS)
        else:
            vx, vy, vz = sp.vel
        ex, ey = vx - vel[0], vy - vel[1]
        ex_b, ey_b = cy * ex + sy * ey, -sy * ex + cy * ey
        pitch = self._limit(self.vel["x"].update(ex_b), RP_LIMIT_DEG)
        roll = self._limit(-self.vel["y"].update(ey_b), RP_LIMIT_DEG)
        self.attitude_desired = (roll, pitch)
        raw = self.vel["z"].update(vz - vel[2])
        self.thrust_from_position = max(self.param("posCtlPid.thrustMin"),
                                        min(60000.0, raw * THRUST_SCALE
                                            + self.param("posCtlPid.thrustBase")))

    @staticmethod
    def _limit(v: float, lim: float) -> float:
        return max(-lim, min(lim, v))

    def attitude_step(self, sp: Setpoint, euler_deg: tuple[float, float, float],
                      rates_dps: tuple[float, float, float], level_out: bool) -> ControlOutput:
        """500 Hz attitude and rate loops; ``level_out`` is the watchdog's WarningLevelOut."""
        roll_m, pitch_m, yaw_m = euler_deg
        if sp.mode == Mode.ATTITUDE:
            thrust = sp.thrust
            roll_sp, pitch_sp = math.degrees(sp.roll), math.degrees(sp.pitch)
        else:
            thrust = self.thrust_from_position
            roll_sp, pitch_sp = self.attitude_desired
        yaw_rate_sp = math.degrees(sp.yaw_rate)
        roll_rate_mode = sp.mode == Mode.ATTITUDE and sp.roll_is_rate
        pitch_rate_mode = sp.mode == Mode.ATTITUDE and sp.pitch_is_rate
        if level_out:
            roll_sp = pitch_sp = yaw_rate_sp = 0.0
            roll_rate_mode = pitch_rate_mode = False
        if sp.yaw_is_rate or level_out:
            self.yaw_desired_deg = _wrap_deg(self.yaw_desired_deg + yaw_rate_sp * ATTITUDE_DT)
        else:
            self.yaw_desired_deg = _wrap_deg(math.degrees(sp.yaw))
        roll_rate = roll_sp if roll_rate_mode else self.att["roll"].update(roll_sp - roll_m)
        pitch_rate = pitch_sp if pitch_rate_mode else self.att["pitch"].update(pitch_sp - pitch_m)
        yaw_rate = self.att["yaw"].update(_wrap_deg(self.yaw_desired_deg - yaw_m))
        p, q, r = rates_dps
        lim = CONTROL_LIMIT
        out = ControlOutput(
            thrust=thrust,
            roll=self._limit(self.rate["roll"].update(roll_rate - p), lim),
            pitch=self._limit(self.rate["pitch"].update(pitch_rate - q), lim),
            yaw=self._limit(self.rate["yaw"].update(yaw_rate - r), lim))
        if thrust <= 0:
            self.reset()
            self.yaw_desired_deg = yaw_m
            out = ControlOutput()
        self.out = out
        return out


def legacy_mixer(c: ControlOutput) -> tuple[int, int, int, int]:
    """Motor PWM ratios 0..65535 from the control output (module docstring)."""
    if c.thrust <= 0:
        return (0, 0, 0, 0)
    r, p, y = c.roll / 2.0, -c.pitch / 2.0, -c.yaw
    t = c.thrust
    m = [t - r + p + y, t - r - p - y, t + r - p + y, t + r + p - y]
    excess = max(m) - PWM_MAX
    if excess > 0:
        m = [v - excess for v in m]
    return tuple(int(max(0.0, min(PWM_MAX, v))) for v in m)  # type: ignore[return-value,unused-ignore]
