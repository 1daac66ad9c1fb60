"""crazyflow's system-identified Crazyflie (utiasDSL, PyPI ``crazyflow``) as the SITL's
vehicle: the firmware services (radio, commander, supervisor, log, params) stay ours, the
attitude loop and the body are theirs.

crazyflow's identified models (``so_rpy``, ``so_rpy_rotor``) were fitted from the attitude
and thrust a Crazyflie's firmware was asked for to the motion that followed: the firmware's
attitude controller, mixer and rotors are inside the fit. So the plant's input is what the
firmware's PID controller hands its attitude loop, ``attitudeDesired`` and the thrust (the
setpoint's in attitude mode, the position controller's in hover or position mode), in the
identified model's units:

    roll, pitch [rad]  = attitudeDesired, as ZYX Euler angles of body FLU (crazyflow's "xyz";
                         the firmware's legacy pitch negated)
    yaw [rad]          = attitudeDesired.yaw (the firmware integrates a yaw-rate setpoint)
    thrust [N]         = 4 f*, f* = c / 65535 F_MAX per motor, 0 when f* < F_MIN (the
                         battery-compensated map of cf2_defconfig), 0 whenever the supervisor
                         stops the motors

crazyflow's dynamics need scipy >= 1.17 and jax, which do not install beside cflib, so they
run in a child process (:mod:`sim.independent.crazyflow_server`) under another Python:
``$FLIGHTCTL_CRAZYFLOW_PYTHON``, else ``.venv-crazyflow/bin/python`` next to the project
(``make crazyflow`` creates it). The child advances CHUNK milliseconds per request with the
command held; contact with the floor or the deck stays this project's rule
(:meth:`sim.plant.QuadrotorPlant._ground`), applied every millisecond, and a contact, a new
command or a new disturbance restarts the chunk from the corrected state.
"""

from __future__ import annotations

import atexit
import json
import math
import os
import subprocess
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from flightctl.errors import ConfigError
from flightctl.vehicle import Vehicle
from sim.crazyflie.controller import AttitudeDemand
from sim.crazyflie.thrust import F_MAX_N, F_MIN_N, PWM_MAX
from sim.plant import DEFAULT_FRICTION_MU, QuadrotorPlant

PYTHON_ENV = "FLIGHTCTL_CRAZYFLOW_PYTHON"
MODELS = ("so_rpy", "so_rpy_rotor")
DRONE = "cf2x_L250"
CHUNK = 10
STATE_LEN = 14
SERVER = Path(__file__).with_name("crazyflow_server.py")
PLANT_PREFIX = "crazyflow:"


class CrazyflowMissingError(ConfigError):
    """No Python with crazyflow to run the independent plant; the message says how to get one."""


def crazyflow_python() -> str:
    """The interpreter that has crazyflow (module docstring), or CrazyflowMissingError."""
    env = os.environ.get(PYTHON_ENV)
    if env:
        if not Path(env).is_file():
            raise CrazyflowMissingError(f"{PYTHON_ENV}={env}: no such interpreter")
        return env
    local = Path(__file__).resolve().parents[2] / ".venv-crazyflow" / "bin" / "python"
    if local.is_file():
        return str(local)
    raise CrazyflowMissingError(
        "the crazyflow plant needs a Python with crazyflow 0.4 (scipy >= 1.17, so not this "
        f"one): run `make crazyflow` in the project, or set {PYTHON_ENV}")


def model_of(plant: str) -> str | None:
    """``"crazyflow:so_rpy"`` -> ``"so_rpy"``; ``"sitl"`` -> None; anything else ValueError."""
    if plant == "sitl":
        return None
    model = plant.removeprefix(PLANT_PREFIX)
    if not plant.startswith(PLANT_PREFIX) or model not in MODELS:
        raise ValueError(f"plant must be sitl or one of "
                         f"{', '.join(PLANT_PREFIX + m for m in MODELS)}, got {plant!r}")
    return model


class _Server:
    """One child process answering chunk requests (module docstring of the server)."""

    def __init__(self, python: str, model: str) -> None:
        self.log = tempfile.TemporaryFile()  # noqa: SIM115 - lives as long as the child
        self.proc = subprocess.Popen([python, str(SERVER), model, DRONE, str(CHUNK)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self.log)
        assert self.proc.stdout is not None and self.proc.stdin is not None
        self.out, self.inp = self.proc.stdin, self.proc.stdout
        line = self.inp.readline()
        if not line:
            raise CrazyflowMissingError(f"{python}: the crazyflow plant did not start: "
                                        f"{self._tail()}")
        self.info = json.loads(line)

    def _tail(self) -> str:
        self.proc.wait(timeout=5)
        self.log.seek(0)
        lines = [x for x in self.log.read().decode(errors="replace").splitlines() if x.strip()]
        return lines[-1] if lines else f"exit status {self.proc.returncode}"

    def advance(self, request: np.ndarray) -> np.ndarray:
        self.out.write(np.asarray(request, "<f8").tobytes())
        self.out.flush()
        n = 8 * CHUNK * STATE_LEN
        data = self.inp.read(n)
        if len(data) < n:
            raise RuntimeError(f"the crazyflow plant stopped: {self._tail()}")
        return np.frombuffer(data, "<f8").reshape(CHUNK, STATE_LEN)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.out.close()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()


_SERVERS: dict[tuple[str, str], _Server] = {}


def _server(model: str) -> _Server:
    """One child per (interpreter, model) and process: starting one costs seconds (jax),
    so Monte Carlo runs in a worker share it."""
    python = crazyflow_python()
    key = (python, model)
    if key not in _SERVERS or _SERVERS[key].proc.poll() is not None:
        _SERVERS[key] = _Server(python, model)
    return _SERVERS[key]


@atexit.register
def _close_servers() -> None:
    for s in _SERVERS.values():
        s.close()


def model_info(model: str) -> dict[str, object]:
    """The identified model's parameters (mass, thrust range, crazyflow version)."""
    return dict(_server(model).info)


def command_for(demand: AttitudeDemand) -> tuple[float, float, float, float]:
    """The crazyflow command (roll, pitch, yaw [rad], collective thrust [N]) for what the
    firmware's controller asks of its attitude loop (module docstring)."""
    per_motor = min(max(demand.thrust, 0.0), PWM_MAX) / PWM_MAX * F_MAX_N
    thrust = 4.0 * per_motor if demand.motors_on and per_motor >= F_MIN_N else 0.0
    return (math.radians(demand.roll_deg), -math.radians(demand.pitch_deg),
            math.radians(demand.yaw_deg), thrust)


class CrazyflowPlant(QuadrotorPlant):
    """The plant of the module docstring; state and contact bookkeeping as the base class's
    (``state.thrusts`` holds a quarter of crazyflow's thrust state per motor)."""

    def __init__(self, model: str, vehicle: Vehicle, dt_s: float = 0.001,
                 floor_z_m: float | None = None, friction_mu: float = DEFAULT_FRICTION_MU
                 ) -> None:
        if dt_s != 0.001:
            raise ValueError("the crazyflow plant steps at 1 kHz")
        self.server = _server(model)
        info = self.server.info
        self.model = model
        body = replace(vehicle, mass_kg=float(info["mass_kg"]))
        super().__init__(body, dt_s, floor_z_m=floor_z_m, friction_mu=friction_mu)
        self._chunk: list[np.ndarray] = []
        self._key: tuple[float, ...] | None = None

    def advance_demand(self, demand: AttitudeDemand) -> None:
        """One millisecond with the firmware's controller asking ``demand``."""
        cmd = command_for(demand)
        dist = tuple(float(v) for v in self.external_force)
        self._ext = dist           # the contact's normal force counts it (_friction)
        key = (*cmd, *dist)
        if not self._chunk or key != self._key:
            s = self.state
            w, x, y, z = s.quat.tolist()
            request = np.array([*s.pos, x, y, z, w, *s.vel, *s.rates, float(np.sum(s.thrusts)),
                                *cmd, *dist])
            self._chunk = list(self.server.advance(request))
            self._key = key
        c = self._chunk.pop(0)
        t = float(c[13]) / 4.0
        y_ours = [*c[0:3].tolist(), *c[7:10].tolist(), float(c[6]), *c[3:6].tolist(),
                  *c[10:13].tolist(), t, t, t, t]
        before = list(y_ours)
        y_ours = self._ground(y_ours)
        if y_ours != before:
            self._chunk = []       # the contact changed the state: restart from it
        self.time_s += self.dt
        self._unpack(y_ours)

