"""Onboard control as the firmware's PID controller runs it (controller_pid.c and friends).

Rates: attitude and rate loops at 500 Hz (even 1 kHz steps), position/velocity loop at 100 Hz
(every tenth step). Gains are read from the parameter table (``pid_attitude.*``,
``pid_rate.*``, ``velCtlPid.*``, ``posCtlPid.*``), so a param write takes effect at the next
reload. Everything here is in firmware units (:mod:`sim.crazyflie.fwtypes`): degrees, the
legacy nose-up pitch p_fw, thrust 0..60000. Each PID channel is

    e = r - y,   u = kp e + ki sat(sum e dt, +-ilimit) - kd (y_k - y_{k-1}) / dt + kff r

with the derivative on the measurement (no kick on a setpoint step) and unfiltered by
default. On a change of the setpoint's axis modes, and whenever the thrust is 0, every PID is
reset to the measured state (no bump). The rate loop sees the legacy pitch rate -q and its
outputs saturate at +-32767 (truncated to integers). The legacy mixer, r = roll/2, p = pitch/2
truncated to integers, y = -yaw_out:

    m1 = T - r + p + y,  m2 = T - r - p - y,  m3 = T + r - p + y,  m4 = T + r + p - y

then battery compensation (:mod:`sim.crazyflie.thrust`) and the cap that subtracts any excess
over 65535 from all four motors and floors each at 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from sim.crazyflie.fwtypes import AxisMode, FwModes, FwSetpoint, FwState

ATTITUDE_DT = 1.0 / 500.0
POSITION_DT = 1.0 / 100.0
PWM_MAX = 65535
INT16_LIMIT = 32767
RP_LIMIT_DEG = 20.0
RP_LIMIT_OVERHEAD = 1.10
VEL_MAX_MPS = 1.0
THRUST_SCALE = 1000.0
# Integral limits of platform_defaults_cf2.h (compile-time constants, not params).
ATTITUDE_ILIMIT = {"roll": 20.0, "pitch": 20.0, "yaw": 360.0}
RATE_ILIMIT = {"roll": 33.3, "pitch": 33.3, "yaw": 166.7}
DEFAULT_ILIMIT = 5000.0


INT32_MAX = 2 ** 31 - 1


def _trunc(v: float) -> int:
    """The Cortex-M4's float -> int32 conversion: towards zero, saturating, NaN -> 0 (so a
    NaN gain written over the link gives what the real drone does, not an exception)."""
    if v != v:
        return 0
    if v >= INT32_MAX:
        return INT32_MAX
    if v <= -INT32_MAX - 1:
        return -INT32_MAX - 1
    return int(v)


def _cap_deg(a: float) -> float:
    """capAngle: into [-180, 180] by whole turns. Far out of range (a yaw rate of 1e11
    deg/s from a fuzzed packet) the firmware's loop would spin for ever; one fmod does it."""
    if not math.isfinite(a):
        return math.nan
    if abs(a) > 540.0:
        a = math.fmod(a, 360.0)
    while a > 180.0:
        a -= 360.0
    while a < -180.0:
        a += 360.0
    return a


class Pid:
    """One PID channel (see the module docstring)."""

    def __init__(self, dt: float, ilimit: float = DEFAULT_ILIMIT,
                 output_limit: float = 0.0) -> None:
        self.dt = dt
        self.kp = self.ki = self.kd = self.kff = 0.0
        self.ilimit = ilimit
        self.output_limit = output_limit
        self.desired = 0.0
        self.integ = 0.0
        self.prev_measured = 0.0

    def set_gains(self, kp: float, ki: float, kd: float) -> None:
        self.kp, self.ki, self.kd = kp, ki, kd

    def reset(self, actual: float) -> None:
        self.integ = 0.0
        self.prev_measured = actual

    def update(self, measured: float, wrap: bool = False) -> float:
        error = self.desired - measured
        delta = -(measured - self.prev_measured)
        if wrap:
            error = _wrap_once(error)
            delta = _wrap_once(delta)
        out = self.kp * error + self.kd * (delta / self.dt)
        self.integ += error * self.dt
        if self.ilimit != 0.0:
            self.integ = max(-self.ilimit, min(self.ilimit, self.integ))
        out += self.ki * self.integ + self.kff * self.desired
        if self.output_limit != 0.0:
            out = max(-self.output_limit, min(self.output_limit, out))
        self.prev_measured = measured
        return out


def _wrap_once(a: float) -> float:
    if a > 180.0:
        return a - 360.0
    if a < -180.0:
        return a + 360.0
    return a


def _sat16(v: float) -> int:
    if v > INT16_LIMIT:
        return INT16_LIMIT
    if v < -INT16_LIMIT:
        return -INT16_LIMIT
    return _trunc(v)


@dataclass
class ControlOutput:
    """Mixer inputs in firmware units: thrust 0..60000, roll/pitch/yaw commands +-32767
    (yaw already negated for the mixer, as controller_pid.c hands it over)."""

    thrust: float = 0.0
    roll: int = 0
    pitch: int = 0
    yaw: int = 0


@dataclass(frozen=True)
class AttitudeDemand:
    """What the controller asks of its attitude loop in one step: ``attitudeDesired`` [deg]
    (legacy pitch, nose up positive) and the thrust 0..60000, and whether the motors run."""

    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    thrust: float
    motors_on: bool


class PidController:
    """Cascaded position -> velocity -> attitude -> rate PID controller."""

    def __init__(self, param: Callable[[str], float]) -> None:
        self.param = param
        a = ATTITUDE_DT
        self.att = {k: Pid(a, ATTITUDE_ILIMIT[k]) for k in ("roll", "pitch", "yaw")}
        self.rate = {k: Pid(a, RATE_ILIMIT[k]) for k in ("roll", "pitch", "yaw")}
        vel_limit = RP_LIMIT_DEG * RP_LIMIT_OVERHEAD
        self.vel = {"x": Pid(POSITION_DT, output_limit=vel_limit),
                    "y": Pid(POSITION_DT, output_limit=vel_limit), "z": Pid(POSITION_DT)}
        self.pos = {k: Pid(POSITION_DT) for k in ("x", "y", "z")}
        self.yaw_desired = 0.0
        self.roll_desired = self.pitch_desired = 0.0
        self.actuator_thrust = 0.0
        self.out = ControlOutput()
        self._prev_modes = FwModes()
        self.reload()

    def reload(self) -> None:
        p = self.param
        for axis in ("roll", "pitch", "yaw"):
            self.att[axis].set_gains(p(f"pid_attitude.{axis}_kp"), p(f"pid_attitude.{axis}_ki"),
                                     p(f"pid_attitude.{axis}_kd"))
            self.rate[axis].set_gains(p(f"pid_rate.{axis}_kp"), p(f"pid_rate.{axis}_ki"),
                                      p(f"pid_rate.{axis}_kd"))
        for axis in ("x", "y", "z"):
            self.vel[axis].set_gains(p(f"velCtlPid.v{axis}Kp"), p(f"velCtlPid.v{axis}Ki"),
                                     p(f"velCtlPid.v{axis}Kd"))
            self.pos[axis].set_gains(p(f"posCtlPid.{axis}Kp"), p(f"posCtlPid.{axis}Ki"),
                                     p(f"posCtlPid.{axis}Kd"))

    def reinitialize(self, st: FwState) -> None:
        """controllerPidReinitialize: every PID reset to the measured state."""
        for axis, actual in zip("xyz", st.pos, strict=True):
            self.pos[axis].reset(actual)
        for pid in self.vel.values():
            pid.reset(0.0)
        self.att["roll"].reset(st.roll)
        self.att["pitch"].reset(st.pitch)
        self.att["yaw"].reset(st.yaw)
        for pid in self.rate.values():
            pid.reset(0.0)
        self.roll_desired, self.pitch_desired = st.roll, st.pitch

    def demand(self, motors_on: bool) -> AttitudeDemand:
        """What this step asked of the attitude loop (``attitudeDesired`` and the thrust)."""
        return AttitudeDemand(self.roll_desired, self.pitch_desired, self.yaw_desired,
                              float(self.out.thrust), motors_on)

    def step(self, sp: FwSetpoint, st: FwState, tick: int) -> ControlOutput:
        """One 1 kHz stabilizer step (``tick`` the step count) of controller_pid.c."""
        m = sp.modes
        if m != self._prev_modes:
            self._prev_modes = m
            self.reinitialize(st)
        attitude_tick = tick % 2 == 0
        if attitude_tick:
            if m.yaw == AxisMode.VELOCITY:
                self.yaw_desired = _cap_deg(self.yaw_desired + sp.yaw_rate * ATTITUDE_DT)
            elif m.yaw == AxisMode.ABS:
                self.yaw_desired = sp.yaw
            self.yaw_desired = _cap_deg(self.yaw_desired)
        if tick % 10 == 0:
            self._position(sp, st)
        out = self.out
        if attitude_tick:
            if m.z == AxisMode.DISABLE:
                self.actuator_thrust = sp.thrust
            if m.x == AxisMode.DISABLE or m.y == AxisMode.DISABLE:
                self.roll_desired, self.pitch_desired = sp.roll, sp.pitch
            att = self.att
            att["roll"].desired, att["pitch"].desired = self.roll_desired, self.pitch_desired
            att["yaw"].desired = self.yaw_desired
            roll_rate = att["roll"].update(st.roll)
            pitch_rate = att["pitch"].update(st.pitch)
            yaw_rate = att["yaw"].update(st.yaw, wrap=True)
            if m.roll == AxisMode.VELOCITY:
                roll_rate = sp.roll_rate
            if m.pitch == AxisMode.VELOCITY:
                pitch_rate = sp.pitch_rate
            gx, gy, gz = st.gyro
            r = self.rate
            r["roll"].desired, r["pitch"].desired, r["yaw"].desired = \
                roll_rate, pitch_rate, yaw_rate
            out = ControlOutput(out.thrust, _sat16(r["roll"].update(gx)),
                                _sat16(r["pitch"].update(-gy)), -_sat16(r["yaw"].update(gz)))
        out = ControlOutput(self.actuator_thrust, out.roll, out.pitch, out.yaw)
        if out.thrust == 0:
            out = ControlOutput()
            self.reinitialize(st)
            self.yaw_desired = st.yaw
        self.out = out
        return out

    def _position(self, sp: FwSetpoint, st: FwState) -> None:
        """The 100 Hz position -> velocity -> (roll, pitch, thrust) loop, for the axes whose
        mode asks for it (position_controller_pid.c in outline: world velocity rotated into
        the yaw frame, tilt limited to +-20 deg, thrust = 1000 u + thrustBase)."""
        m = sp.modes
        if m.x == AxisMode.DISABLE and m.y == AxisMode.DISABLE and m.z == AxisMode.DISABLE:
            return
        yaw = math.radians(st.yaw)
        cy, sy = math.cos(yaw), math.sin(yaw)
        target_v = list(sp.vel)
        for i, axis in enumerate("xyz"):
            if (m.x, m.y, m.z)[i] == AxisMode.ABS:
                pid = self.pos[axis]
                pid.desired = sp.pos[i]
                target_v[i] = _limit(pid.update(st.pos[i]), VEL_MAX_MPS)
        vx, vy = target_v[0], target_v[1]
        bx, by = cy * vx + sy * vy, -sy * vx + cy * vy
        evx, evy = cy * st.vel[0] + sy * st.vel[1], -sy * st.vel[0] + cy * st.vel[1]
        self.vel["x"].desired, self.vel["y"].desired = bx, by
        self.pitch_desired = _limit(-self.vel["x"].update(evx), RP_LIMIT_DEG)
        self.roll_desired = _limit(-self.vel["y"].update(evy), RP_LIMIT_DEG)
        self.vel["z"].desired = target_v[2]
        raw = self.vel["z"].update(st.vel[2])
        self.actuator_thrust = max(self.param("posCtlPid.thrustMin"),
                                   min(60000.0, raw * THRUST_SCALE
                                       + self.param("posCtlPid.thrustBase")))


def _limit(v: float, lim: float) -> float:
    return max(-lim, min(lim, v))


def legacy_mixer(c: ControlOutput) -> tuple[int, int, int, int]:
    """powerDistributionLegacy: uncapped per-motor commands (module docstring)."""
    r, p, y, t = _trunc(c.roll / 2.0), _trunc(c.pitch / 2.0), c.yaw, c.thrust
    return (_trunc(t - r + p + y), _trunc(t - r - p - y), _trunc(t + r - p + y),
            _trunc(t + r + p - y))


def cap_motors(m: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    """powerDistributionCap: the excess of the highest motor over 65535 off all four, each
    floored at the idle thrust (0 on a Crazyflie 2.x without arming)."""
    excess = max(0, max(m) - PWM_MAX)
    return tuple(max(0, v - excess) for v in m)  # type: ignore[return-value]
