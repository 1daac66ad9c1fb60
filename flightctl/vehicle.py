"""The vehicle file: physical constants of the quadrotor shared by controller and simulator.

Only parameters live here, never equations: the controller's model (flightctl.model) and the
simulator's plant (sim.plant) each implement the physics from these numbers independently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from flightctl.errors import ConfigError
from flightctl.schema import Field, read_toml, validate

DEFAULT_VEHICLE = "crazyflie2.toml"
THRUST_MAPS = ("linear", "pwm-quadratic")
"""How the firmware turns the station's thrust command into rotor thrust: "linear" for a
battery-compensated build (cf2_defconfig: command / 65535 x rotor_thrust_max_n per rotor),
"pwm-quadratic" for a build without compensation (the command is the PWM duty u and the
vehicle's curve k1 u^2 + k2 u + k3 applies)."""
COMMAND_SCALE = 65535
LEGACY_THRUST_MAX = 60000
"""The commander's cap on a legacy setpoint's thrust (crtp_commander_rpyt.c)."""

VEHICLE_SCHEMA = {
    "vehicle": {
        "name": Field("str"),
        "mass_kg": Field("float", 1e-3, 10.0, unit="kg"),
        "gravity_mps2": Field("float", 9.0, 10.5, unit="m/s^2"),
    },
    "inertia": {
        "ixx_kgm2": Field("float", 1e-9, 1.0, unit="kg m^2"),
        "iyy_kgm2": Field("float", 1e-9, 1.0, unit="kg m^2"),
        "izz_kgm2": Field("float", 1e-9, 1.0, unit="kg m^2"),
    },
    "geometry": {
        "arm_length_m": Field("float", 1e-3, 2.0, unit="m"),
        "layout": Field("str", choices=("x",)),
    },
    "thrust": {
        "k1_n": Field("float", 0.0, 100.0, unit="N"),
        "k2_n": Field("float", 0.0, 100.0, unit="N"),
        "k3_n": Field("float", 0.0, 10.0, unit="N"),
    },
    "torque": {
        "q1_m": Field("float", 0.0, 1.0, unit="m"),
        "q2_nm": Field("float", -1.0, 1.0, unit="N m"),
    },
    "motors": {
        "spin_ccw": Field("bools", length=4),
        "time_constant_s": Field("float", 0.0, 1.0, unit="s"),
        "command_min": Field("float", 0.0, 1.0),
        "command_max": Field("float", 0.0, 1.0),
        "pwm_max": Field("int", 1, 2**32 - 1),
    },
    "aero": {
        "drag_n_s_per_m": Field("floats", 0.0, 10.0, length=3, unit="N s/m"),
    },
    "firmware": {
        "thrust_map": Field("str", choices=THRUST_MAPS, default="linear"),
        "rotor_thrust_max_n": Field("float", 1e-3, 100.0, unit="N", default=0.12),
    },
}


@dataclass(frozen=True)
class Vehicle:
    """Constants of one quadrotor (SI). Motors are numbered M1..M4 as on the Crazyflie.

    Motor i sits in the body frame (FLU) at ``motor_xy[i]``; in the X layout
    M1 (+d, -d) front-right, M2 (-d, -d) back-right, M3 (-d, +d) back-left, M4 (+d, +d)
    front-left, with d = L / sqrt(2).
    """

    name: str
    mass_kg: float
    gravity_mps2: float
    inertia_kgm2: tuple[float, float, float]
    arm_length_m: float
    k1_n: float
    k2_n: float
    k3_n: float
    q1_m: float
    q2_nm: float
    spin_ccw: tuple[bool, bool, bool, bool]
    motor_time_constant_s: float
    command_min: float
    command_max: float
    pwm_max: int
    drag_n_s_per_m: tuple[float, float, float]
    thrust_map: str = "linear"
    rotor_thrust_max_n: float = 0.12
    source: str = "<built-in>"

    @property
    def moment_arm_m(self) -> float:
        """d = L / sqrt(2), the lever of each motor about the roll and pitch axes."""
        return self.arm_length_m / math.sqrt(2.0)

    @property
    def motor_xy(self) -> np.ndarray:
        """4x2 motor positions [m] in the body frame, rows M1..M4."""
        d = self.moment_arm_m
        return np.array([[d, -d], [-d, -d], [-d, d], [d, d]])

    @property
    def yaw_sign(self) -> np.ndarray:
        """Sign of each motor's reaction torque about body z: -1 for a CCW rotor, +1 for CW."""
        return np.array([-1.0 if ccw else 1.0 for ccw in self.spin_ccw])

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_mps2

    def thrust_n(self, u: np.ndarray | float) -> np.ndarray | float:
        """f(u) = k1 u^2 + k2 u + k3 per motor [N]."""
        return self.k1_n * u * u + self.k2_n * u + self.k3_n

    def thrust_slope(self, u: np.ndarray | float) -> np.ndarray | float:
        """f'(u) = 2 k1 u + k2 [N per unit command]."""
        return 2.0 * self.k1_n * u + self.k2_n

    def command_for_thrust(self, f: np.ndarray | float) -> np.ndarray | float:
        """Inverse thrust curve u = (-k2 + sqrt(k2^2 - 4 k1 (k3 - f))) / (2 k1), clipped to the
        command range (a thrust below f(0) maps to 0). A Python float (the loop's per-tick
        collective) goes through math: four numpy calls on a scalar cost 20-30 us on a cold
        cache, each tick, twice."""
        if isinstance(f, float):
            root = math.sqrt(max(self.k2_n ** 2 - 4.0 * self.k1_n * (self.k3_n - f), 0.0))
            return min(max((-self.k2_n + root) / (2.0 * self.k1_n), self.command_min),
                       self.command_max)
        disc = np.maximum(self.k2_n ** 2 - 4.0 * self.k1_n * (self.k3_n - np.asarray(f)), 0.0)
        u = (-self.k2_n + np.sqrt(disc)) / (2.0 * self.k1_n)
        # minimum/maximum: np.clip costs 3 us a call, four times these two (the loop's tick)
        return np.minimum(np.maximum(u, self.command_min), self.command_max)

    @property
    def max_total_thrust_n(self) -> float:
        return 4.0 * float(self.thrust_n(self.command_max))

    def rotor_thrust_for_command(self, command: float) -> float:
        """What one rotor delivers for a legacy thrust command 0..65535 [N], by the
        firmware's thrust map."""
        if self.thrust_map == "linear":
            return command / COMMAND_SCALE * self.rotor_thrust_max_n
        return float(self.thrust_n(command / self.pwm_max))

    def command_for_collective(self, thrust_n: float) -> float:
        """The legacy thrust command (unclipped) whose four rotors give ``thrust_n`` [N]:
        c = T / 4 / F_max x 65535 (linear map) or c = f^-1(T / 4) x pwm_max."""
        if self.thrust_map == "linear":
            return thrust_n / 4.0 / self.rotor_thrust_max_n * COMMAND_SCALE
        return float(self.command_for_thrust(thrust_n / 4.0)) * self.pwm_max

    @property
    def max_collective_n(self) -> float:
        """The most collective thrust a legacy setpoint can ask for (60000 of 65535)."""
        return 4.0 * self.rotor_thrust_for_command(LEGACY_THRUST_MAX)


def vehicle_file_text(vehicle: Vehicle) -> str:
    """The TOML text the vehicle was loaded from (the shipped file for the default)."""
    if vehicle.source.startswith("<package>/"):
        ref = resources.files("flightctl") / "data" / vehicle.source.removeprefix("<package>/")
        return ref.read_text(encoding="utf-8")
    return Path(vehicle.source).read_text(encoding="utf-8")


def load_vehicle(path: str | Path | None = None) -> Vehicle:
    """Load and validate a vehicle file; ``None`` loads the shipped Crazyflie 2.0 file."""
    if path is None:
        ref = resources.files("flightctl") / "data" / DEFAULT_VEHICLE
        source = f"<package>/{DEFAULT_VEHICLE}"
        import tomllib

        data = tomllib.loads(ref.read_text(encoding="utf-8"))
    else:
        path = Path(path)
        source = str(path)
        data = read_toml(path)
    v = validate(source, data, VEHICLE_SCHEMA)
    motors = v["motors"]
    if motors["command_min"] >= motors["command_max"]:
        raise ConfigError(f"{source}: motors.command_min must be below motors.command_max")
    vehicle = Vehicle(
        name=v["vehicle"]["name"],
        mass_kg=v["vehicle"]["mass_kg"],
        gravity_mps2=v["vehicle"]["gravity_mps2"],
        inertia_kgm2=(v["inertia"]["ixx_kgm2"], v["inertia"]["iyy_kgm2"],
                      v["inertia"]["izz_kgm2"]),
        arm_length_m=v["geometry"]["arm_length_m"],
        k1_n=v["thrust"]["k1_n"],
        k2_n=v["thrust"]["k2_n"],
        k3_n=v["thrust"]["k3_n"],
        q1_m=v["torque"]["q1_m"],
        q2_nm=v["torque"]["q2_nm"],
        spin_ccw=tuple(motors["spin_ccw"]),
        motor_time_constant_s=motors["time_constant_s"],
        command_min=motors["command_min"],
        command_max=motors["command_max"],
        pwm_max=motors["pwm_max"],
        drag_n_s_per_m=tuple(v["aero"]["drag_n_s_per_m"]),
        thrust_map=v["firmware"]["thrust_map"],
        rotor_thrust_max_n=v["firmware"]["rotor_thrust_max_n"],
        source=source,
    )
    if vehicle.max_total_thrust_n <= vehicle.weight_n:
        raise ConfigError(f"{source}: the thrust curve at command_max "
                          f"({vehicle.max_total_thrust_n:.3f} N for four motors) cannot lift "
                          f"vehicle.mass_kg ({vehicle.weight_n:.3f} N)")
    if vehicle.max_collective_n <= vehicle.weight_n:
        raise ConfigError(f"{source}: firmware.rotor_thrust_max_n gives at most "
                          f"{vehicle.max_collective_n:.3f} N through the firmware, which cannot "
                          f"lift vehicle.mass_kg ({vehicle.weight_n:.3f} N)")
    return vehicle
