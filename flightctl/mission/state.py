"""The mission's inputs, state and outputs: plain frozen records, world ENU, SI units."""

from __future__ import annotations

from dataclasses import dataclass

from flightctl.mission.phases import Demand, GuidanceMode, Phase

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class MissionInputs:
    """Everything one mission step looks at, sampled at loop time ``t_s`` [s]."""

    t_s: float
    """Loop time [s] (any monotonic origin)."""
    vehicle_pos_m: Vec3
    """Estimated vehicle position [m], world ENU."""
    vehicle_vel_mps: Vec3
    """Estimated vehicle velocity [m/s], world ENU."""
    position_std_m: float
    """Estimator 1-sigma position uncertainty [m]."""
    platform_pos_m: Vec3 | None
    """Deck centre at the deck surface [m], world ENU; None without a valid platform feed."""
    platform_vel_mps: Vec3 | None
    """Deck velocity [m/s], world ENU; None without a valid platform feed."""
    floor_z_m: float
    """Floor height [m] (0 normally)."""
    preflight_ok: bool
    """The preflight checks pass."""
    demand: Demand
    """The safety monitor's demand (the most severe one)."""
    airborne: bool
    """The vehicle supervisor says flying (false on the ground and after a stop)."""
    deck_acc_mps2: float | None = None
    """Peak horizontal deck acceleration [m/s^2]: in DESCEND and TOUCHDOWN predicted over the
    touchdown window (None: unknown, the deck counts as calm); in APPROACH, for a vehicle short
    of climb (MissionConfig.turn_descent_min_climb_mps2), the larger of the one observed over
    FlightConfig.follow_memory_s and the one predicted over the whole descent (inf until that
    long has been observed), else None."""
    climb_mps2: float | None = None
    """Vertical acceleration the vehicle can add to a level hover within the torque margin,
    from the learnt thrust scale s: g (margin s T_max / (m g) - 1) [m/s^2]; None when
    unknown."""
    follow_acc_mps2: float | None = None
    """Horizontal acceleration the vehicle can hold at full thrust without sinking,
    g sqrt((s T_max / (m g))^2 - 1) [m/s^2]; None when unknown (any deck counts as one it
    can follow)."""
    platform_landing_ok: bool = True
    """The platform source's fix quality allows a landing (a GPS fix: RTK fixed); tracking
    goes on without it, the descent does not."""

    @property
    def feed_valid(self) -> bool:
        """Both the deck position and velocity are known."""
        return self.platform_pos_m is not None and self.platform_vel_mps is not None


@dataclass(frozen=True)
class MissionState:
    """Everything the mission remembers between steps."""

    phase: Phase
    phase_since_s: float
    """Loop time the current phase was entered [s]."""
    gates_ok_since_s: float | None
    """APPROACH: loop time since which all descent gates have held, None while they do not [s]."""
    aborts: int
    """Number of times ABORT was entered."""
    takeoff_xy_m: tuple[float, float] | None
    """World x-y held in TAKEOFF (where it started) and LAND_IN_PLACE (where it started) [m]."""
    descent_z_m: float | None
    """Reference height above the landing surface, ramped down at the descent rate [m]:
    above the deck surface in DESCEND, above the floor in LAND_IN_PLACE; None otherwise."""
    hold_point_m: Vec3 | None = None
    """The fixed world point held while a HOLD demand or a lost platform feed lasts [m]."""
    last_deck_z_m: float | None = None
    """Deck surface height at the last valid platform sample [m], world ENU."""
    last_t_s: float | None = None
    """Loop time of the previous step [s] (None before the first)."""
    contact_since_s: float | None = None
    """DESCEND: loop time since which the vehicle has rested on the deck (see
    MissionConfig.contact_height_m), None while it does not [s]."""


@dataclass(frozen=True)
class Guidance:
    """What the controller should do this step."""

    mode: GuidanceMode
    target_m: Vec3 | None
    """Point to hold or track [m], world ENU (None for IDLE, MOTORS_IDLE, STOP)."""
    target_vel_mps: Vec3 | None
    """Velocity of that point [m/s], world ENU (None for IDLE, MOTORS_IDLE, STOP)."""
    height_above_deck_m: float | None
    """TRACK_DECK: the height offset above the deck surface in ``target_m`` [m]."""


@dataclass(frozen=True)
class Transition:
    """A phase change at ``t_s`` [s]: ``source`` -> ``target`` by the table row ``condition``."""

    t_s: float
    source: Phase
    target: Phase
    condition: str


def initial_state(t_s: float) -> MissionState:
    """The state at loop time ``t_s`` [s]: PREFLIGHT, no aborts, nothing remembered."""
    return MissionState(phase=Phase.PREFLIGHT, phase_since_s=t_s, gates_ok_since_s=None,
                        aborts=0, takeoff_xy_m=None, descent_z_m=None)
