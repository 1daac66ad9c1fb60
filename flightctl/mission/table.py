"""The landing transition table: ordered rows of (source phases, condition, predicate, target).

:func:`flightctl.mission.machine.step` evaluates the rows in order against the state after this
step's timers were updated; the first row whose source matches the phase and whose predicate
holds wins, so there is at most one transition per step. A row with target None is a guard: the
phase stays and no later row is looked at (a HOLD demand freezes the phase this way).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

from flightctl.mission.config import MissionConfig
from flightctl.mission.geometry import deck_frame_offset, horizontal_error, relative_speed
from flightctl.mission.phases import Demand, Phase
from flightctl.mission.state import MissionInputs, MissionState

Predicate = Callable[[MissionState, MissionInputs, MissionConfig], bool]

TIME_EPS_S = 1e-9
HEADING_MIN_SPEED_MPS = 0.1
"""Below this deck speed its direction of travel (the deck's long axis) is not known."""
"""Slack on elapsed-time comparisons so loop times summed from a period still trip on time."""

STOP_SOURCES = frozenset({Phase.PREFLIGHT, Phase.TAKEOFF, Phase.APPROACH, Phase.DESCEND,
                          Phase.TOUCHDOWN, Phase.ABORT, Phase.LAND_IN_PLACE})
"""Phases a STOP demand ends: every non-terminal one (PREFLIGHT too: never take off then)."""
LAND_SOURCES = frozenset({Phase.TAKEOFF, Phase.APPROACH, Phase.DESCEND, Phase.ABORT})
"""Phases a LAND_IN_PLACE demand ends (TOUCHDOWN is landing already)."""
HOLD_SOURCES = LAND_SOURCES
"""Phases a HOLD demand freezes (LAND_IN_PLACE and TOUCHDOWN carry on: they are the safe way
down already; PREFLIGHT does not take off, see :func:`preflight_passed`)."""


class Row(NamedTuple):
    """One row of the table."""

    source: Phase | frozenset[Phase]
    condition: str
    predicate: Predicate
    target: Phase | None

    def applies_to(self, phase: Phase) -> bool:
        """Whether this row is looked at in ``phase``."""
        return phase in self.source if isinstance(self.source, frozenset) else phase is self.source


def elapsed(since_s: float | None, t_s: float, duration_s: float) -> bool:
    """At least ``duration_s`` [s] has passed from ``since_s`` to ``t_s`` (False if None)."""
    return since_s is not None and t_s - since_s >= duration_s - TIME_EPS_S


def deck_surface_z(state: MissionState, inputs: MissionInputs) -> float:
    """Deck surface height [m], world ENU: the feed's, else the last known, else the floor."""
    if inputs.platform_pos_m is not None:
        return inputs.platform_pos_m[2]
    if state.last_deck_z_m is not None:
        return state.last_deck_z_m
    return inputs.floor_z_m


def gates_ok(inputs: MissionInputs, config: MissionConfig) -> bool:
    """All three DESCEND entry gates hold right now (False without a feed, on NaN, on a
    platform fix that is not landing grade, or over a deck the vehicle cannot follow down:
    :func:`deck_followable`)."""
    if inputs.platform_pos_m is None or inputs.platform_vel_mps is None or \
            not inputs.platform_landing_ok or not deck_followable(inputs, config):
        return False
    return (horizontal_error(inputs.vehicle_pos_m, inputs.platform_pos_m)
            <= config.gate_horizontal_m
            and relative_speed(inputs.vehicle_vel_mps, inputs.platform_vel_mps)
            <= config.gate_rel_speed_mps
            and inputs.position_std_m <= config.gate_position_std_m)


def deck_followable(inputs: MissionInputs, config: MissionConfig) -> bool:
    """A vehicle with turn_descent_min_climb_mps2 of climb or more (or unknown) may descend
    over any deck; a weaker one only while the deck's peak acceleration, observed over the
    last while and predicted over the descent (APPROACH's deck_acc_mps2), stays within what it
    can hold level at full thrust (follow_acc_mps2). Tilted past its thrust to chase a turn a
    vehicle sinks; descending into one without climb left, it cannot stop before the deck."""
    climb, acc, limit = inputs.climb_mps2, inputs.deck_acc_mps2, inputs.follow_acc_mps2
    if climb is None or climb >= config.turn_descent_min_climb_mps2 or limit is None:
        return True
    return acc is not None and acc <= limit


def _demand_is(demand: Demand) -> Predicate:
    def predicate(state: MissionState, inputs: MissionInputs, config: MissionConfig) -> bool:
        return inputs.demand is demand
    predicate.__name__ = f"demand_is_{demand.name.lower()}"
    return predicate


def preflight_passed(state: MissionState, inputs: MissionInputs, config: MissionConfig) -> bool:
    """Preflight ok and the safety monitor demands nothing."""
    return inputs.preflight_ok and inputs.demand is Demand.NONE


def preflight_timed_out(state: MissionState, inputs: MissionInputs,
                        config: MissionConfig) -> bool:
    """PREFLIGHT has lasted preflight_timeout_s (this row comes after preflight_ok)."""
    return elapsed(state.phase_since_s, inputs.t_s, config.preflight_timeout_s)


def takeoff_reached(state: MissionState, inputs: MissionInputs, config: MissionConfig) -> bool:
    """Within takeoff_tolerance_m of deck surface + hover height, slower than the tolerance,
    and TAKEOFF has lasted takeoff_hold_s."""
    target_z = deck_surface_z(state, inputs) + config.hover_height_m
    return (elapsed(state.phase_since_s, inputs.t_s, config.takeoff_hold_s)
            and abs(inputs.vehicle_pos_m[2] - target_z) <= config.takeoff_tolerance_m
            and math.hypot(*inputs.vehicle_vel_mps) <= config.takeoff_speed_tolerance_mps)


def takeoff_timed_out(state: MissionState, inputs: MissionInputs,
                      config: MissionConfig) -> bool:
    """TAKEOFF has lasted takeoff_timeout_s (this row comes after takeoff_reached)."""
    return elapsed(state.phase_since_s, inputs.t_s, config.takeoff_timeout_s)


def gates_held(state: MissionState, inputs: MissionInputs, config: MissionConfig) -> bool:
    """The descent gates have held continuously for gate_hold_s."""
    return elapsed(state.gates_ok_since_s, inputs.t_s, config.gate_hold_s)


def feed_lost(state: MissionState, inputs: MissionInputs, config: MissionConfig) -> bool:
    """No valid platform feed."""
    return not inputs.feed_valid


def fix_degraded(state: MissionState, inputs: MissionInputs, config: MissionConfig) -> bool:
    """The platform fix is no longer landing grade (an RTK fix fell back to float or 3D)."""
    return not inputs.platform_landing_ok


def horizontal_exceeded(state: MissionState, inputs: MissionInputs,
                        config: MissionConfig) -> bool:
    """Horizontal distance to the deck centre above abort_horizontal_m (or NaN); above the
    wait height, where a miss cannot touch down yet, the looser abort_horizontal_high_m."""
    if inputs.platform_pos_m is None:
        return False
    err = horizontal_error(inputs.vehicle_pos_m, inputs.platform_pos_m)
    limit = config.abort_horizontal_high_m if _above_wait(inputs, config) \
        else config.abort_horizontal_m
    return not err <= limit


def rel_speed_exceeded(state: MissionState, inputs: MissionInputs,
                       config: MissionConfig) -> bool:
    """Horizontal speed relative to the deck above abort_rel_speed_mps (or NaN); above the
    wait height the looser abort_rel_speed_high_mps."""
    if inputs.platform_vel_mps is None or inputs.platform_pos_m is None:
        return False
    speed = relative_speed(inputs.vehicle_vel_mps, inputs.platform_vel_mps)
    limit = config.abort_rel_speed_high_mps if _above_wait(inputs, config) \
        else config.abort_rel_speed_mps
    return not speed <= limit


def descent_speed(descent_z_m: float, config: MissionConfig) -> float:
    """The reference sink rate at a reference height above the deck: descend_speed_mps down to
    the wait height, final_descend_speed_mps below it (a soft touchdown)."""
    return config.descend_speed_mps if descent_z_m > config.wait_height_m \
        else config.final_descend_speed_mps


def _above_wait(inputs: MissionInputs, config: MissionConfig) -> bool:
    """Higher above the deck than the wait height (2 cm tolerance): no touchdown soon."""
    assert inputs.platform_pos_m is not None
    return inputs.vehicle_pos_m[2] - inputs.platform_pos_m[2] > config.wait_height_m - 0.02


def below_touchdown_height(state: MissionState, inputs: MissionInputs,
                           config: MissionConfig) -> bool:
    """Vehicle height above the deck surface below touchdown_height_m, and the deck calm."""
    if inputs.platform_pos_m is None or not deck_calm(inputs, config):
        return False
    return inputs.vehicle_pos_m[2] - inputs.platform_pos_m[2] < config.touchdown_height_m


def final_descent_clear(inputs: MissionInputs, config: MissionConfig) -> bool:
    """Below the wait height only over a calm deck and within the final-descent gate: the
    horizontal distance to the deck centre within final_gate_horizontal_m and its component
    across the deck's direction of travel, |-sin(h) dx + cos(h) dy| with h = atan2(v_y, v_x)
    of the deck's velocity, within final_gate_across_m (a deck slower than
    HEADING_MIN_SPEED_MPS: the whole distance)."""
    if inputs.platform_pos_m is None or not deck_calm(inputs, config):
        return False
    distance = horizontal_error(inputs.vehicle_pos_m, inputs.platform_pos_m)
    if distance > config.final_gate_horizontal_m:
        return False
    vel = inputs.platform_vel_mps
    if vel is None or math.hypot(vel[0], vel[1]) < HEADING_MIN_SPEED_MPS:
        return distance <= config.final_gate_across_m
    _, across = deck_frame_offset(inputs.vehicle_pos_m, inputs.platform_pos_m,
                                  math.atan2(vel[1], vel[0]))
    return abs(across) <= config.final_gate_across_m


def deck_calm(inputs: MissionInputs, config: MissionConfig) -> bool:
    """The deck's predicted acceleration allows a level touchdown (unknown counts as calm)."""
    acc = inputs.deck_acc_mps2
    return acc is None or acc <= config.touchdown_max_deck_acc_mps2


def resting_on_deck(state: MissionState, inputs: MissionInputs, config: MissionConfig) -> bool:
    """In the final descent (reference below the wait height), the vehicle within
    contact_height_m above the deck estimate, its reference below it (pulled down) and yet
    |vz - vz_deck| < contact_speed_mps: something holds it up, the deck. It stands on it now.
    (Following the reference down it sinks at final_descend_speed_mps.)"""
    if (state.phase is not Phase.DESCEND or state.descent_z_m is None
            or state.descent_z_m >= config.wait_height_m
            or inputs.platform_pos_m is None or inputs.platform_vel_mps is None):
        return False
    height = inputs.vehicle_pos_m[2] - inputs.platform_pos_m[2]
    sink = inputs.vehicle_vel_mps[2] - inputs.platform_vel_mps[2]
    return (state.descent_z_m < height < config.contact_height_m
            and abs(sink) < config.contact_speed_mps)


def contact_held(state: MissionState, inputs: MissionInputs, config: MissionConfig) -> bool:
    """The vehicle has rested on the deck for contact_hold_s (a touchdown the height gate
    missed because the deck estimate is low)."""
    return elapsed(state.contact_since_s, inputs.t_s, config.contact_hold_s)


def idle_elapsed(state: MissionState, inputs: MissionInputs, config: MissionConfig) -> bool:
    """TOUCHDOWN has lasted touchdown_idle_s."""
    return elapsed(state.phase_since_s, inputs.t_s, config.touchdown_idle_s)


def aborts_exhausted(state: MissionState, inputs: MissionInputs, config: MissionConfig) -> bool:
    """More aborts than max_aborts."""
    return state.aborts > config.max_aborts


def back_at_hover(state: MissionState, inputs: MissionInputs, config: MissionConfig) -> bool:
    """With a feed, within takeoff_tolerance_m of the hover height above the deck surface."""
    if inputs.platform_pos_m is None or not inputs.feed_valid:
        return False
    height = inputs.vehicle_pos_m[2] - inputs.platform_pos_m[2]
    return abs(height - config.hover_height_m) <= config.takeoff_tolerance_m


def on_ground(state: MissionState, inputs: MissionInputs, config: MissionConfig) -> bool:
    """After land_in_place_min_s: below ground_height_m above the floor and no longer sinking
    (|vz| < ground_speed_mps: the floor holds it) with the position known (a finite
    position_std_m: not a prediction through stale telemetry), or not airborne."""
    if not elapsed(state.phase_since_s, inputs.t_s, config.land_in_place_min_s):
        return False
    known = math.isfinite(inputs.position_std_m)
    down = (inputs.vehicle_pos_m[2] - inputs.floor_z_m < config.ground_height_m
            and abs(inputs.vehicle_vel_mps[2]) < config.ground_speed_mps)
    return (known and down) or not inputs.airborne


TRANSITIONS: tuple[Row, ...] = (
    Row(STOP_SOURCES, "demand_stop", _demand_is(Demand.STOP), Phase.STOPPED),
    Row(LAND_SOURCES, "demand_land_in_place", _demand_is(Demand.LAND_IN_PLACE),
        Phase.LAND_IN_PLACE),
    Row(HOLD_SOURCES, "demand_hold", _demand_is(Demand.HOLD), None),
    Row(Phase.PREFLIGHT, "preflight_ok", preflight_passed, Phase.TAKEOFF),
    Row(Phase.PREFLIGHT, "preflight_timeout", preflight_timed_out, Phase.STOPPED),
    Row(Phase.TAKEOFF, "takeoff_reached", takeoff_reached, Phase.APPROACH),
    Row(Phase.TAKEOFF, "takeoff_timeout", takeoff_timed_out, Phase.LAND_IN_PLACE),
    Row(Phase.APPROACH, "gates_held", gates_held, Phase.DESCEND),
    Row(Phase.DESCEND, "feed_lost", feed_lost, Phase.ABORT),
    Row(Phase.DESCEND, "fix_degraded", fix_degraded, Phase.ABORT),
    Row(Phase.DESCEND, "abort_horizontal", horizontal_exceeded, Phase.ABORT),
    Row(Phase.DESCEND, "abort_rel_speed", rel_speed_exceeded, Phase.ABORT),
    Row(Phase.DESCEND, "touchdown_height", below_touchdown_height, Phase.TOUCHDOWN),
    Row(Phase.DESCEND, "deck_contact", contact_held, Phase.TOUCHDOWN),
    Row(Phase.TOUCHDOWN, "idle_elapsed", idle_elapsed, Phase.LANDED),
    Row(Phase.ABORT, "aborts_exhausted", aborts_exhausted, Phase.LAND_IN_PLACE),
    Row(Phase.ABORT, "back_at_hover", back_at_hover, Phase.APPROACH),
    Row(Phase.LAND_IN_PLACE, "on_ground", on_ground, Phase.LANDED),
)
"""The landing state machine; see the module docstring for how it is evaluated."""


_ROWS_BY_PHASE = {phase: tuple(row for row in TRANSITIONS if row.applies_to(phase))
                  for phase in Phase}
"""The rows each phase looks at, in table order (the table filtered once, not every tick)."""


def first_match(state: MissionState, inputs: MissionInputs,
                config: MissionConfig) -> Row | None:
    """The first row of TRANSITIONS that applies to the phase and whose predicate holds."""
    for row in _ROWS_BY_PHASE[state.phase]:
        if row.predicate(state, inputs, config):
            return row
    return None
