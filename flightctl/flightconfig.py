"""The frozen configuration of a flight: controller, mission, safety, actuation, estimation."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, replace

from flightctl.control.attitude_mpc import AttitudeLoopModel, AttitudeMpcConfig
from flightctl.control.config import MpcConfig
from flightctl.mission import MissionConfig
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
    ROUTE = "route"
    """The learned periodic route (flightctl.estimation.route) in front of the turn UKF: for a
    beacon on a deck that repeats its course; falls back to the UKF whenever it does not."""


@dataclass(frozen=True)
class FlightConfig:
    mpc: MpcConfig = field(default_factory=MpcConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    touchdown_window_s: float = 0.45      # deck acceleration look-ahead below the wait height
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    actuation: Actuation = Actuation.ATTITUDE
    control_model: ControlModel = ControlModel.ATTITUDE
    attitude_loop: AttitudeLoopModel = field(default_factory=AttitudeLoopModel)
    attitude_mpc: AttitudeMpcConfig = field(default_factory=AttitudeMpcConfig)
    attitude_lookahead: int = 2
    telemetry_sigma_m: float = 0.0        # vehicle KF measurement noise (0: use telemetry raw)
    telemetry_sigma_mps: float = 0.0
    platform_model: PlatformModel = PlatformModel.ROUTE
    platform_sigma_m: float = 0.02        # platform fix noise the predictor assumes
    platform_sigma_mps: float = 0.02
    command_delay_s: float = 0.0          # extra prediction for the uplink (added to telemetry age)
    deck_length_m: float = 0.20
    deck_width_m: float = 0.10
    floor_z_m: float = 0.0
    touchdown_thrust_fraction: float = 1.0   # TOUCHDOWN thrust cap start, x hover thrust
    # Learn the thrust scale in flight and send T / s (offset-free height with a wrong mass
    # or thrust map; flightctl.estimation.thrust_scale). Attitude actuation only.
    estimate_thrust_scale: bool = True
    max_duration_s: float = 40.0
    max_target_acc_mps2: float = 6.0          # cap on the platform acceleration fed forward
    # The loop thread's SCHED_FIFO priority in real time (flightctl.realtime; None: the
    # normal policy). Refused without CAP_SYS_NICE; the flight goes on and the log says so.
    realtime_priority: int | None = 10
    # The SCHED_FIFO priority of the process's other threads (cflib's link threads, the
    # beacon reader) while the loop runs: below the loop's, so a thread holding the
    # interpreter lock is never preempted by another process while the loop waits for it.
    companion_priority: int | None = 5
    # With both priorities applied, run the process's threads on one CPU while the loop runs
    # (flightctl.realtime.one_cpu): a companion then runs only while the loop waits, and can
    # no longer hold the interpreter lock while the loop computes.
    one_cpu: bool = True

    def with_(self, **changes: object) -> FlightConfig:
        return replace(self, **changes)  # type: ignore[arg-type]
