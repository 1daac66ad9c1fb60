"""The real firmware's PID controller and mixer, through its official Python bindings.

``cffirmware`` is the SWIG module that crazyflie-firmware builds from its own sources
(``make cf2_defconfig && make bindings_python``; ``tools/firmware_traces.py --build`` does it
for a checkout). It is never part of this project: when it is importable, the SITL can fly
the real ``controllerPid`` + ``powerDistribution`` + ``powerDistributionCap`` in place of the
imitation in :mod:`sim.crazyflie.controller`, and the trace recorder drives it.

The bindings hold the controller in C globals, so one process has one real controller.
Its gains are the compiled defaults (``platform_defaults_cf2.h``): the bindings do not expose
the PID objects, so ``pid_attitude.*`` / ``pid_rate.*`` param writes do not reach it.
"""

from __future__ import annotations

import importlib
import os
import sys
from types import ModuleType
from typing import Any

from flightctl.errors import ConfigError
from sim.crazyflie.fwtypes import FwSetpoint, FwState

BINDINGS_ENV = "CFFIRMWARE_PATH"
"""A folder holding a built ``cffirmware`` module (a firmware checkout's ``build/``)."""


class FirmwareBindingsMissingError(ConfigError):
    """``cffirmware`` cannot be imported; the message says how to build it."""


def load_bindings() -> ModuleType:
    """Import ``cffirmware``, from ``$CFFIRMWARE_PATH`` first when it is set."""
    path = os.environ.get(BINDINGS_ENV)
    if path and path not in sys.path:
        sys.path.insert(0, path)
    try:
        return importlib.import_module("cffirmware")
    except ImportError as exc:
        raise FirmwareBindingsMissingError(
            "the real firmware's bindings (cffirmware) are not importable: build them with "
            "'python tools/firmware_traces.py --firmware PATH --build' and set "
            f"{BINDINGS_ENV}=PATH/build ({exc})") from exc


def bindings_available() -> bool:
    try:
        load_bindings()
    except FirmwareBindingsMissingError:
        return False
    return True


class RealPidController:
    """controller_pid.c and the legacy mixer of power_distribution_quadrotor.c, run from the
    firmware's own code. Same calls as the imitation: ``step`` then ``mix``."""

    def __init__(self) -> None:
        self.fw = load_bindings()
        fw = self.fw
        fw.controllerPidInit()
        self._control = fw.control_t()
        self._setpoint = fw.setpoint_t()
        self._state = fw.state_t()
        self._sensors = fw.sensorData_t()
        self._uncapped = fw.motors_thrust_uncapped_t()
        self._pwm = fw.motors_thrust_pwm_t()
        # A null setpoint reinitialises every PID and the yaw reference (thrust 0 branch).
        self.step(FwSetpoint(), FwState(), 2)

    def step(self, sp: FwSetpoint, st: FwState, tick: int) -> tuple[float, int, int, int]:
        """One stabilizer step ``tick`` (1 kHz count): control (thrust, roll, pitch, yaw)."""
        s = self._setpoint
        m = sp.modes
        s.mode.x, s.mode.y, s.mode.z = int(m.x), int(m.y), int(m.z)
        s.mode.roll, s.mode.pitch, s.mode.yaw = int(m.roll), int(m.pitch), int(m.yaw)
        s.mode.quat = 0
        s.attitude.roll, s.attitude.pitch, s.attitude.yaw = sp.roll, sp.pitch, sp.yaw
        s.attitudeRate.roll, s.attitudeRate.pitch = sp.roll_rate, sp.pitch_rate
        s.attitudeRate.yaw = sp.yaw_rate
        s.thrust = sp.thrust
        s.position.x, s.position.y, s.position.z = sp.pos
        s.velocity.x, s.velocity.y, s.velocity.z = sp.vel
        s.velocity_body = False
        t = self._state
        t.attitude.roll, t.attitude.pitch, t.attitude.yaw = st.roll, st.pitch, st.yaw
        t.position.x, t.position.y, t.position.z = st.pos
        t.velocity.x, t.velocity.y, t.velocity.z = st.vel
        g = self._sensors.gyro
        g.x, g.y, g.z = st.gyro
        c = self._control
        self.fw.controllerPid(c, s, self._sensors, t, tick)
        return float(c.thrust), int(c.roll), int(c.pitch), int(c.yaw)

    def mix(self) -> tuple[int, int, int, int]:
        """The legacy mixer's uncapped per-motor thrust commands of the last control."""
        self.fw.powerDistribution(self._control, self._uncapped)
        mm = self._uncapped.motors
        return int(mm.m1), int(mm.m2), int(mm.m3), int(mm.m4)

    def cap(self, motors: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
        """powerDistributionCap: the excess over 65535 off every motor, floor at idle (0)."""
        u: Any = self._uncapped.motors
        u.m1, u.m2, u.m3, u.m4 = motors
        self.fw.powerDistributionCap(self._uncapped, self._pwm)
        p = self._pwm.motors
        return int(p.m1), int(p.m2), int(p.m3), int(p.m4)
