"""One pure step of the landing state machine: timers, the transition table, then guidance.

A step (1) advances what runs inside the current phase (the descent reference ramp, the gate
timer, the last known deck height), (2) evaluates :data:`~flightctl.mission.table.TRANSITIONS`
on that, applying the target phase's entry actions if a row fires, (3) fixes or releases the hold
point, and (4) derives the guidance of the resulting phase. World ENU, SI units throughout.
"""

from __future__ import annotations

from dataclasses import replace

from flightctl.mission.config import MissionConfig
from flightctl.mission.phases import Demand, GuidanceMode, Phase
from flightctl.mission.state import Guidance, MissionInputs, MissionState, Transition, Vec3
from flightctl.mission.table import (
    HOLD_SOURCES,
    deck_surface_z,
    descent_speed,
    final_descent_clear,
    first_match,
    gates_ok,
    resting_on_deck,
)

_ZERO: Vec3 = (0.0, 0.0, 0.0)
_IDLE = Guidance(GuidanceMode.IDLE, None, None, None)
_STOP = Guidance(GuidanceMode.STOP, None, None, None)
_MOTORS_IDLE = Guidance(GuidanceMode.MOTORS_IDLE, None, None, None)


def step(state: MissionState, inputs: MissionInputs,
         config: MissionConfig) -> tuple[MissionState, Guidance, Transition | None]:
    """Advance the mission by one loop step at ``inputs.t_s``.

    Returns the new state, the guidance for this step and the transition taken (None if the
    phase did not change). At most one transition happens per step.
    """
    advanced = _advance(state, inputs, config)
    row = first_match(advanced, inputs, config)
    transition = None
    if row is not None and row.target is not None:
        transition = Transition(inputs.t_s, advanced.phase, row.target, row.condition)
        advanced = _enter(advanced, row.target, inputs)
    new = replace(_fix_hold_point(advanced, inputs, config), last_t_s=inputs.t_s)
    return new, guidance_for(new, inputs, config, transition), transition


def takeoff_guidance(state: MissionState, inputs: MissionInputs,
                     config: MissionConfig) -> Guidance:
    """The guidance TAKEOFF would give if it were entered at this step (the hover point
    above where the vehicle stands): what PREFLIGHT plans ahead, so that the planner is known
    to solve the first airborne tick before the motors start."""
    return guidance_for(_enter(state, Phase.TAKEOFF, inputs), inputs, config)


def holding(state: MissionState, inputs: MissionInputs) -> bool:
    """A HOLD demand freezes the current phase."""
    return inputs.demand is Demand.HOLD and state.phase in HOLD_SOURCES


def _advance(state: MissionState, inputs: MissionInputs, config: MissionConfig) -> MissionState:
    """The state one step on inside the current phase, before any transition."""
    t = inputs.t_s
    dt = 0.0 if state.last_t_s is None else max(0.0, t - state.last_t_s)
    descent = state.descent_z_m
    if descent is not None and not holding(state, inputs):
        if state.phase is Phase.DESCEND:
            # Standing on the deck already, climbing back would lift it off: keep the
            # reference going down while the contact timer runs.
            if final_descent_clear(inputs, config) or descent > config.wait_height_m \
                    or resting_on_deck(state, inputs, config):
                descent = max(0.0, descent - descent_speed(descent, config) * dt)
            else:
                # No touchdown window: do not loiter low over a deck about to turn; climb
                # back to the wait height, where the looser abort gates apply.
                descent = min(config.wait_height_m, descent + config.descend_speed_mps * dt)
        elif state.phase is Phase.LAND_IN_PLACE:
            descent = max(0.0, descent - config.land_in_place_speed_mps * dt)
    gates_since = None
    if (state.phase is Phase.APPROACH and inputs.demand is Demand.NONE
            and gates_ok(inputs, config)):
        gates_since = t if state.gates_ok_since_s is None else state.gates_ok_since_s
    deck_z = state.last_deck_z_m if inputs.platform_pos_m is None else inputs.platform_pos_m[2]
    advanced = replace(state, descent_z_m=descent, gates_ok_since_s=gates_since,
                       last_deck_z_m=deck_z)
    contact_since = None
    if resting_on_deck(advanced, inputs, config):
        contact_since = t if state.contact_since_s is None else state.contact_since_s
    if contact_since == advanced.contact_since_s:
        return advanced
    return replace(advanced, contact_since_s=contact_since)


def _enter(state: MissionState, target: Phase, inputs: MissionInputs) -> MissionState:
    """The state on entering ``target`` at ``inputs.t_s``: timers reset, entry actions done."""
    x, y, z = inputs.vehicle_pos_m
    new = replace(state, phase=target, phase_since_s=inputs.t_s, gates_ok_since_s=None,
                  hold_point_m=None, descent_z_m=None, contact_since_s=None)
    if target is Phase.TAKEOFF:
        return replace(new, takeoff_xy_m=(x, y))
    if target is Phase.DESCEND:
        # Ramp down from the current height above the deck (the gates needed a feed).
        deck_z = deck_surface_z(state, inputs)
        return replace(new, descent_z_m=max(0.0, z - deck_z))
    if target is Phase.ABORT:
        return replace(new, aborts=state.aborts + 1)
    if target is Phase.LAND_IN_PLACE:
        return replace(new, takeoff_xy_m=(x, y), descent_z_m=max(0.0, z - inputs.floor_z_m))
    return new


def _fix_hold_point(state: MissionState, inputs: MissionInputs,
                    config: MissionConfig) -> MissionState:
    """Fix the hold point when a hold starts, keep it while it lasts, drop it when it ends.

    A HOLD demand holds the vehicle's position when it started. A lost feed in APPROACH or
    ABORT holds the position where it was lost, raised to at least the hover height above the
    last known deck surface (ABORT must climb even blind).
    """
    # Over a moving deck a world-fixed hold would fly off it: while the feed is valid, a HOLD
    # in APPROACH or DESCEND keeps tracking at the current height (the descent is frozen).
    demanded = holding(state, inputs) and not (
        state.phase in (Phase.APPROACH, Phase.DESCEND) and inputs.feed_valid)
    blind = state.phase in (Phase.APPROACH, Phase.ABORT) and not inputs.feed_valid
    if not (demanded or blind):
        return replace(state, hold_point_m=None) if state.hold_point_m is not None else state
    if state.hold_point_m is not None:
        return state
    x, y, z = inputs.vehicle_pos_m
    if not demanded and state.last_deck_z_m is not None:
        z = max(z, state.last_deck_z_m + config.hover_height_m)
    return replace(state, hold_point_m=(x, y, z))


def guidance_for(state: MissionState, inputs: MissionInputs, config: MissionConfig,
                 transition: Transition | None = None) -> Guidance:
    """The guidance of ``state`` (after this step's transition) for the controller.

    STOP on the step that enters LANDED or STOPPED, IDLE in those phases afterwards.
    """
    if transition is not None and transition.target in (Phase.LANDED, Phase.STOPPED):
        return _STOP
    phase = state.phase
    if phase in (Phase.PREFLIGHT, Phase.LANDED, Phase.STOPPED):
        return _IDLE
    if phase is Phase.TOUCHDOWN:
        return _MOTORS_IDLE
    if state.hold_point_m is not None:
        return _hold(state.hold_point_m)
    x, y, z = inputs.vehicle_pos_m
    hx, hy = state.takeoff_xy_m if state.takeoff_xy_m is not None else (x, y)
    if phase is Phase.TAKEOFF:
        return _hold((hx, hy, deck_surface_z(state, inputs) + config.hover_height_m))
    if phase is Phase.LAND_IN_PLACE:
        height = state.descent_z_m if state.descent_z_m is not None else z - inputs.floor_z_m
        sink = config.land_in_place_speed_mps if height > 0.0 else 0.0
        return Guidance(GuidanceMode.HOLD_POINT, (hx, hy, inputs.floor_z_m + height),
                        (0.0, 0.0, -sink), None)
    if inputs.platform_pos_m is None or inputs.platform_vel_mps is None:
        return _hold((x, y, z))  # unreachable: a blind APPROACH/ABORT has a hold point
    if phase is Phase.DESCEND and state.descent_z_m is not None:
        waiting = not final_descent_clear(inputs, config) \
            and state.descent_z_m <= config.wait_height_m
        if holding(state, inputs):
            sink = 0.0
        elif waiting:  # climbing back to the wait height, or holding it
            sink = -config.descend_speed_mps \
                if state.descent_z_m < config.wait_height_m - 1e-9 else 0.0
        else:
            sink = descent_speed(state.descent_z_m, config) if state.descent_z_m > 0.0 else 0.0
        return _track(inputs.platform_pos_m, inputs.platform_vel_mps, state.descent_z_m, sink)
    return _track(inputs.platform_pos_m, inputs.platform_vel_mps, config.hover_height_m, 0.0)


def _hold(point: Vec3) -> Guidance:
    return Guidance(GuidanceMode.HOLD_POINT, point, _ZERO, None)


def _track(deck_m: Vec3, deck_vel_mps: Vec3, height_m: float, sink_mps: float) -> Guidance:
    """TRACK_DECK at ``height_m`` above the deck, the reference sinking at ``sink_mps``."""
    target = (deck_m[0], deck_m[1], deck_m[2] + height_m)
    vel = (deck_vel_mps[0], deck_vel_mps[1], deck_vel_mps[2] - sink_mps)
    return Guidance(GuidanceMode.TRACK_DECK, target, vel, height_m)
