"""The frozen configuration of a flight: controller, mission, safety, actuation, estimation."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace

from flightctl.control.attitude_mpc import AttitudeLoopModel, AttitudeMpcConfig
from flightctl.control.config import MpcConfig
from flightctl.errors import ConfigError
from flightctl.mission import MissionConfig
from flightctl.realtime import RealtimeConfig
from flightctl.safety import SafetyConfig


class Actuation(enum.Enum):
    """What the loop sends to the vehicle."""

    ATTITUDE = "attitude"
    """Roll, pitch, yaw rate and collective thrust: the only safe path on the real firmware."""
    MOTORS = "motors"
    """Normalised motor commands: lock-step simulation only."""


class ControlModel(enum.Enum):
    """The plant model the MPC plans with when it sends attitude setpoints."""

    ATTITUDE = "attitude"
    """The closed onboard attitude loop (identified on the SITL): the MPC's inputs are the
    roll/pitch setpoints and vertical acceleration it sends."""
    MOTOR_PLANNED = "motor-planned"
    """The motor-level model; its predicted attitude ``attitude_lookahead`` steps ahead, its
    collective thrust sum f(u_i) and predicted yaw rate are sent."""


class PlatformModel(enum.Enum):
    """The platform estimator."""

    TURN = "turn"
    """Unscented KF on a turn model with varying turn rate and speed: for a beacon (10 Hz)."""
    JERK = "jerk"
    """Constant-jerk KF with coordinated-turn prediction: for a fix every control tick."""
    IMM = "imm"
    """The turn UKF as a two-mode IMM, steady and agile (flightctl.estimation.imm): noisy fixes
    averaged while the deck drives straight or circles, turns still followed."""
    ROUTE = "route"
    """The learned periodic route (flightctl.estimation.route) in front of the IMM turn filter:
    for a beacon on a deck that repeats its course; falls back to the IMM whenever it does not."""


CLEAN_FIX_VEL_SIGMA_MPS = 1e-3
"""Below this velocity noise a fix counts as exact (a simulated deck, motion capture)."""


def platform_model_for(configured: PlatformModel, fix_hz: float, tick_hz: float,
                       vel_sigma_mps: float) -> PlatformModel:
    """The platform estimator a feed gets: the jerk filter for exact fixes every control tick
    (the paper's setup, where it is the better model), else the configured one (jerk
    configured: the route model). The jerk filter fed 2 cm/s velocity noise at 100 Hz misses
    the deck's velocity by 35 cm/s rms; the IMM under the route model by 1.4."""
    if fix_hz >= tick_hz - 1e-9 and vel_sigma_mps < CLEAN_FIX_VEL_SIGMA_MPS:
        return PlatformModel.JERK
    return PlatformModel.ROUTE if configured == PlatformModel.JERK else configured


@dataclass(frozen=True)
class FlightConfig:
    mpc: MpcConfig = field(default_factory=MpcConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    touchdown_window_s: float = 0.45
    """Deck acceleration look-ahead below the wait height."""
    follow_memory_s: float = 3.0
    """A vehicle short of climb (MissionConfig.turn_descent_min_climb_mps2) descends only
    when the deck has not accelerated harder than it can follow for this long, nor is
    predicted to over the descent [s]."""
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    actuation: Actuation = Actuation.ATTITUDE
    """What the loop sends: attitude setpoints (the real firmware's only path) or motor
    commands (lock-step only)."""
    control_model: ControlModel = ControlModel.ATTITUDE
    """The model the MPC plans with under attitude actuation: the identified attitude loop,
    or the motor-level model."""
    attitude_loop: AttitudeLoopModel = field(default_factory=AttitudeLoopModel)
    attitude_mpc: AttitudeMpcConfig = field(default_factory=AttitudeMpcConfig)
    attitude_lookahead: int = 2
    """Motor-planned control model: the attitude predicted this many steps ahead is sent."""
    telemetry_sigma_m: float = 0.0
    """Vehicle filter measurement noise (0: use the telemetry raw)."""
    telemetry_sigma_mps: float = 0.0
    """Vehicle filter velocity measurement noise (0: use the telemetry raw)."""
    platform_model: PlatformModel = PlatformModel.ROUTE
    """The platform predictor: route (default), turn or jerk."""
    platform_sigma_m: float = 0.02
    """Platform fix noise the predictor assumes."""
    platform_sigma_mps: float = 0.02
    """Platform fix velocity noise the predictor assumes."""
    command_delay_s: float = 0.0
    """Extra prediction for the uplink (added to the telemetry age)."""
    deck_length_m: float = 0.20
    """Deck length, along its heading."""
    deck_width_m: float = 0.10
    """Deck width."""
    floor_z_m: float = 0.0
    """Height of the floor, world ENU."""
    touchdown_thrust_fraction: float = 1.0
    """TOUCHDOWN's thrust cap at its start, as a fraction of the hover thrust."""
    estimate_thrust_scale: bool = True
    """Learn the thrust scale in flight and send T / s: offset-free height with a wrong mass or
    thrust map (flightctl.estimation.thrust_scale). Attitude actuation only."""
    motor_latency_compensation: bool = True
    """Motor actuation: predict the estimate through the motor commands in flight and their
    torques (flightctl.estimation.motor_pipeline), not with the sampled rates held."""
    max_duration_s: float = 40.0
    """A flight longer than this lands in place (and ends 15 s later if it has not landed)."""
    max_target_acc_mps2: float = 6.0
    """Cap on the platform acceleration fed forward."""
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    """How the real-time runner schedules the flight (not the flight itself)."""

    def __post_init__(self) -> None:
        for name, lo, hi in _RANGES:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) \
                    or not math.isfinite(value) or not lo <= value <= hi:
                raise ConfigError(f"FlightConfig.{name} must be a finite number in "
                                  f"[{lo:g}, {hi:g}], got {value!r}")
        if self.max_duration_s <= 0 or self.deck_length_m <= 0 or self.deck_width_m <= 0:
            raise ConfigError("FlightConfig.max_duration_s, deck_length_m and deck_width_m "
                              "must be positive")

    def with_(self, **changes: object) -> FlightConfig:
        return replace(self, **changes)  # type: ignore[arg-type]

    def with_qp_solver(self, backend: str) -> FlightConfig:
        """Both MPCs (motor-level and attitude) on the QP solver ``backend``."""
        return replace(
            self, mpc=replace(self.mpc, solver=replace(self.mpc.solver, backend=backend)),
            attitude_mpc=replace(self.attitude_mpc, solver=replace(
                self.attitude_mpc.solver, backend=backend)))


_RANGES = (("max_duration_s", 0.0, 3600.0), ("touchdown_window_s", 0.0, 5.0),
           ("follow_memory_s", 0.0, 60.0),
           ("telemetry_sigma_m", 0.0, 1.0), ("telemetry_sigma_mps", 0.0, 10.0),
           ("platform_sigma_m", 0.0, 10.0), ("platform_sigma_mps", 0.0, 10.0),
           ("command_delay_s", 0.0, 1.0), ("deck_length_m", 0.0, 10.0),
           ("deck_width_m", 0.0, 10.0), ("floor_z_m", -100.0, 100.0),
           ("touchdown_thrust_fraction", 0.0, 2.0), ("max_target_acc_mps2", 0.0, 50.0))
"""(field, lowest, highest) of FlightConfig's own numbers."""
