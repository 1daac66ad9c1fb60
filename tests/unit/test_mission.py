import math
from dataclasses import replace

import pytest

from flightctl.errors import ConfigError
from flightctl.mission import (
    TRANSITIONS,
    Demand,
    GuidanceMode,
    MissionConfig,
    MissionInputs,
    MissionState,
    Phase,
    deck_frame_offset,
    horizontal_error,
    initial_state,
    relative_speed,
    step,
)

P = Phase
CFG = MissionConfig()
DECK = (1.0, 2.0, 0.5)  # deck centre at the deck surface, world ENU
DECK_V = (0.1, 0.0, 0.0)
HOVER_Z = DECK[2] + CFG.hover_height_m
T0 = 100.0  # when the phase under test was entered


def _inputs(t=T0 + 0.1, pos=(DECK[0], DECK[1], HOVER_Z), vel=DECK_V, std=0.01, deck=DECK,
            deck_vel=DECK_V, floor=0.0, ok=True, demand=Demand.NONE, airborne=True,
            landing_fix=True):
    return MissionInputs(t_s=t, vehicle_pos_m=pos, vehicle_vel_mps=vel, position_std_m=std,
                         platform_pos_m=deck, platform_vel_mps=deck_vel, floor_z_m=floor,
                         preflight_ok=ok, demand=demand, airborne=airborne,
                         platform_landing_ok=landing_fix)


def _state(phase, since=T0, **changes):
    """A plausible state of ``phase``, entered at ``since``."""
    base = MissionState(phase=phase, phase_since_s=since, gates_ok_since_s=None, aborts=0,
                        takeoff_xy_m=None, descent_z_m=None, last_t_s=since)
    per_phase = {
        P.TAKEOFF: {"takeoff_xy_m": (DECK[0], DECK[1])},
        P.DESCEND: {"descent_z_m": 0.4},
        P.ABORT: {"aborts": 1},
        P.LAND_IN_PLACE: {"takeoff_xy_m": (DECK[0], DECK[1]), "descent_z_m": HOVER_Z},
    }
    return replace(base, **{**per_phase.get(phase, {}), **changes})


# --- The transition matrix: every phase under every condition ---------------------------------
# Each case: (state changes, input changes, {phase: (target, condition)}); a phase not listed
# must stay put without a transition. The base situation is hovering at the hover height over
# the deck centre, moving with the deck, 0.1 s after the phase was entered.

NOMINAL = {
    P.PREFLIGHT: (P.TAKEOFF, "preflight_ok"),
    P.TAKEOFF: (P.APPROACH, "takeoff_reached"),
    P.ABORT: (P.APPROACH, "back_at_hover"),
}
STOP_ALL = {p: (P.STOPPED, "demand_stop") for p in P if p not in (P.LANDED, P.STOPPED)}
LAND_ALL = {p: (P.LAND_IN_PLACE, "demand_land_in_place")
            for p in (P.TAKEOFF, P.APPROACH, P.DESCEND, P.ABORT)}
OFF_CENTRE = (DECK[0] + 0.045, DECK[1], HOVER_Z)  # between the gate (3 cm) and abort (6 cm)
FAR_OFF = (DECK[0], DECK[1] + 0.15, HOVER_Z)  # beyond the abort gate at any height
LOW = (DECK[0], DECK[1], DECK[2] + 0.5 * CFG.touchdown_height_m)
ON_FLOOR = (DECK[0] + 1.0, DECK[1], 0.01)
RESTING = (DECK[0], DECK[1], DECK[2] + 0.04)

CASES = {
    "nominal": ({}, {}, NOMINAL),
    "demand_stop": ({}, {"demand": Demand.STOP}, STOP_ALL),
    "demand_stop_on_floor": ({}, {"demand": Demand.STOP, "pos": ON_FLOOR, "t": T0 + 5},
                             STOP_ALL),
    "demand_land_in_place": ({}, {"demand": Demand.LAND_IN_PLACE}, LAND_ALL),
    "demand_land_when_low": ({}, {"demand": Demand.LAND_IN_PLACE, "pos": LOW}, LAND_ALL),
    "demand_hold": ({}, {"demand": Demand.HOLD}, {}),
    "demand_hold_far_off": ({}, {"demand": Demand.HOLD, "pos": FAR_OFF}, {}),
    "demand_hold_low_late": ({}, {"demand": Demand.HOLD, "pos": LOW, "t": T0 + 5}, {
        P.TOUCHDOWN: (P.LANDED, "idle_elapsed"),
    }),
    "preflight_not_ok": ({}, {"ok": False}, {**NOMINAL, P.PREFLIGHT: None}),
    "gates_held": ({"gates_ok_since_s": T0 - 0.15}, {}, {
        **NOMINAL, P.APPROACH: (P.DESCEND, "gates_held"),
    }),
    "gates_held_but_off_centre": ({"gates_ok_since_s": T0 - 0.15}, {"pos": OFF_CENTRE},
                                  NOMINAL),
    "gates_held_but_uncertain": ({"gates_ok_since_s": T0 - 0.15}, {"std": 0.05}, NOMINAL),
    "gates_held_but_drifting": ({"gates_ok_since_s": T0 - 0.15},
                                {"vel": (DECK_V[0], 0.2, 0.0)}, {**NOMINAL, P.TAKEOFF: None}),
    # An RTK fix fallen back to float: tracked, never descended on; a descent turns back.
    "fix_not_landing_grade": ({"gates_ok_since_s": T0 - 0.15}, {"landing_fix": False}, {
        **NOMINAL, P.DESCEND: (P.ABORT, "fix_degraded"),
    }),
    "feed_lost": ({}, {"deck": None, "deck_vel": None}, {
        P.PREFLIGHT: (P.TAKEOFF, "preflight_ok"),
        P.DESCEND: (P.ABORT, "feed_lost"),
    }),
    "feed_velocity_lost": ({}, {"deck_vel": None}, {
        **NOMINAL, P.DESCEND: (P.ABORT, "feed_lost"), P.ABORT: None,
    }),
    "far_off_centre": ({}, {"pos": FAR_OFF}, {
        **NOMINAL, P.DESCEND: (P.ABORT, "abort_horizontal"),
    }),
    "fast_relative": ({}, {"vel": (DECK_V[0] + 1.0, 0.0, 0.0)}, {
        **NOMINAL, P.TAKEOFF: None, P.DESCEND: (P.ABORT, "abort_rel_speed"),
    }),
    "nan_position": ({}, {"pos": (math.nan, math.nan, math.nan)}, {
        P.PREFLIGHT: (P.TAKEOFF, "preflight_ok"),
        P.DESCEND: (P.ABORT, "abort_horizontal"),
    }),
    "touchdown_height": ({}, {"pos": LOW}, {
        P.PREFLIGHT: (P.TAKEOFF, "preflight_ok"),
        P.DESCEND: (P.TOUCHDOWN, "touchdown_height"),
    }),
    # Resting on the deck 4 cm above a low deck estimate (above the 3 cm touchdown height)
    # with the reference pulling it down: TOUCHDOWN after contact_hold_s.
    "deck_contact": ({"descent_z_m": 0.0, "contact_since_s": T0 - 0.1}, {"pos": RESTING}, {
        P.PREFLIGHT: (P.TAKEOFF, "preflight_ok"),
        P.DESCEND: (P.TOUCHDOWN, "deck_contact"),
    }),
    "deck_contact_too_brief": ({"descent_z_m": 0.0, "contact_since_s": T0 + 0.05},
                               {"pos": RESTING}, {P.PREFLIGHT: (P.TAKEOFF, "preflight_ok")}),
    "deck_contact_but_still_sinking": (
        {"descent_z_m": 0.0, "contact_since_s": T0 - 0.1},
        {"pos": RESTING, "vel": (DECK_V[0], 0.0, -CFG.final_descend_speed_mps)},
        {P.PREFLIGHT: (P.TAKEOFF, "preflight_ok")}),
    # (last_t_s = now: the reference does not move on this step)
    "deck_contact_but_waiting_above": ({"descent_z_m": CFG.wait_height_m, "last_t_s": T0 + 0.1,
                                        "contact_since_s": T0 - 0.1}, {"pos": RESTING},
                                       {P.PREFLIGHT: (P.TAKEOFF, "preflight_ok")}),
    "deck_contact_but_reference_above": ({"descent_z_m": 0.045, "last_t_s": T0 + 0.1,
                                          "contact_since_s": T0 - 0.1}, {"pos": RESTING},
                                         {P.PREFLIGHT: (P.TAKEOFF, "preflight_ok")}),
    "timers_elapsed": ({}, {"t": T0 + 20}, {
        **NOMINAL, P.TOUCHDOWN: (P.LANDED, "idle_elapsed"),
    }),
    "preflight_timeout": ({}, {"t": T0 + 20, "ok": False}, {
        **NOMINAL, P.PREFLIGHT: (P.STOPPED, "preflight_timeout"),
        P.TOUCHDOWN: (P.LANDED, "idle_elapsed"),
    }),
    "on_floor_late": ({}, {"pos": ON_FLOOR, "t": T0 + 1}, {
        P.PREFLIGHT: (P.TAKEOFF, "preflight_ok"),
        P.DESCEND: (P.ABORT, "abort_horizontal"),
        P.TOUCHDOWN: (P.LANDED, "idle_elapsed"),
        P.LAND_IN_PLACE: (P.LANDED, "on_ground"),
    }),
    "on_floor_too_soon": ({}, {"pos": ON_FLOOR, "t": T0 + 0.2}, {
        P.PREFLIGHT: (P.TAKEOFF, "preflight_ok"),
        P.DESCEND: (P.ABORT, "abort_horizontal"),
    }),
    "not_airborne_late": ({}, {"airborne": False, "t": T0 + 1}, {
        **NOMINAL, P.TOUCHDOWN: (P.LANDED, "idle_elapsed"),
        P.LAND_IN_PLACE: (P.LANDED, "on_ground"),
    }),
    "aborts_exhausted": ({"aborts": CFG.max_aborts + 1}, {}, {
        **NOMINAL, P.ABORT: (P.LAND_IN_PLACE, "aborts_exhausted"),
    }),
    "aborts_at_limit": ({"aborts": CFG.max_aborts}, {}, NOMINAL),
}


@pytest.mark.parametrize("phase", list(P), ids=lambda p: p.name)
@pytest.mark.parametrize("case", list(CASES))
def test_transition_matrix(case, phase):
    state_changes, input_changes, expected = CASES[case]
    state = _state(phase, **state_changes)
    new, _, transition = step(state, _inputs(**input_changes), CFG)
    outcome = expected.get(phase)
    if outcome is None:
        assert transition is None
        assert new.phase is phase
    else:
        target, condition = outcome
        assert transition is not None
        assert (transition.source, transition.target, transition.condition) == (
            phase, target, condition)
        assert new.phase is target and new.phase_since_s == transition.t_s


def test_table_rows_are_named_uniquely_and_terminal_phases_have_none():
    names = [row.condition for row in TRANSITIONS]
    assert len(names) == len(set(names))
    for terminal in (P.LANDED, P.STOPPED):
        assert not any(row.applies_to(terminal) for row in TRANSITIONS)


# --- Gates ------------------------------------------------------------------------------------

def _run(state, inputs_at, times, config=CFG):
    transitions = []
    guidance = None
    for t in times:
        state, guidance, tr = step(state, inputs_at(t), config)
        if tr is not None:
            transitions.append(tr)
    return state, guidance, transitions


def test_gate_held_shorter_than_gate_hold_does_not_descend():
    state = _state(P.APPROACH, since=0.0)
    times = [k * 0.01 for k in range(20)]  # 0.00 .. 0.19: 0.19 s of good gates
    state, _, transitions = _run(state, lambda t: _inputs(t=t), times)
    assert transitions == [] and state.phase is P.APPROACH
    assert state.gates_ok_since_s == 0.0
    state, _, tr = step(state, _inputs(t=0.2), CFG)
    assert tr is not None and (tr.target, tr.condition) == (P.DESCEND, "gates_held")


def test_a_gate_dropout_restarts_the_hold_timer():
    def inputs_at(t):
        dropout = abs(t - 0.15) < 1e-9
        return _inputs(t=t, pos=OFF_CENTRE if dropout else (DECK[0], DECK[1], HOVER_Z))

    times = [k * 0.01 for k in range(36)]  # good 0..0.14, off at 0.15, good 0.16..0.35
    state, _, transitions = _run(_state(P.APPROACH, since=0.0), inputs_at, times)
    assert transitions == [] and state.gates_ok_since_s == pytest.approx(0.16)
    state, _, tr = step(state, _inputs(t=0.36), CFG)
    assert tr is not None and tr.condition == "gates_held"


def test_gates_do_not_count_during_a_hold_demand():
    state = _state(P.APPROACH, since=0.0)
    state, _, _ = _run(state, lambda t: _inputs(t=t, demand=Demand.HOLD),
                       [k * 0.01 for k in range(50)])
    assert state.gates_ok_since_s is None and state.phase is P.APPROACH


# --- Guidance ---------------------------------------------------------------------------------

def test_takeoff_holds_its_start_xy_at_hover_height_above_the_deck():
    state, g, tr = step(initial_state(0.0), _inputs(t=0.0, pos=(0.2, -0.3, 0.0),
                                                    vel=(0.0, 0.0, 0.0)), CFG)
    assert tr is not None and tr.target is P.TAKEOFF and state.takeoff_xy_m == (0.2, -0.3)
    assert g.mode is GuidanceMode.HOLD_POINT
    assert g.target_m == pytest.approx((0.2, -0.3, DECK[2] + 0.4))
    assert g.target_vel_mps == (0.0, 0.0, 0.0)
    # Without a feed: the last known deck height, and with none ever seen, the floor.
    _, g, _ = step(state, _inputs(t=0.01, pos=(0.2, -0.3, 0.1), deck=None, deck_vel=None), CFG)
    assert g.target_m == pytest.approx((0.2, -0.3, DECK[2] + 0.4))
    blind = replace(state, last_deck_z_m=None)
    _, g, _ = step(blind, _inputs(t=0.01, pos=(0.2, -0.3, 0.1), deck=None, deck_vel=None,
                                  floor=0.05), CFG)
    assert g.target_m == pytest.approx((0.2, -0.3, 0.45))


def test_approach_tracks_the_deck_and_holds_when_the_feed_is_lost():
    state = _state(P.APPROACH)
    state, g, _ = step(state, _inputs(), CFG)
    assert g.mode is GuidanceMode.TRACK_DECK
    assert g.target_m == pytest.approx((DECK[0], DECK[1], HOVER_Z))
    assert g.target_vel_mps == DECK_V and g.height_above_deck_m == CFG.hover_height_m
    lost_at = (1.1, 2.0, 0.88)
    state, g, tr = step(state, _inputs(t=T0 + 0.2, pos=lost_at, deck=None, deck_vel=None), CFG)
    assert tr is None and g.mode is GuidanceMode.HOLD_POINT
    assert g.target_m == pytest.approx((1.1, 2.0, HOVER_Z))  # raised to the hover height
    _, g, _ = step(state, _inputs(t=T0 + 0.3, pos=(1.3, 2.1, 0.8), deck=None, deck_vel=None),
                   CFG)
    assert g.target_m == pytest.approx((1.1, 2.0, HOVER_Z))  # does not drift


def test_hold_demand_holds_where_it_started_until_it_clears():
    """Off the deck (TAKEOFF here) HOLD is a world-fixed point, kept while the demand lasts."""
    state = _state(P.TAKEOFF)
    a, b = (1.02, 2.01, 0.93), (1.2, 2.2, 0.7)
    state, g, tr = step(state, _inputs(pos=a, demand=Demand.HOLD), CFG)
    assert tr is None and g.mode is GuidanceMode.HOLD_POINT and g.target_m == a
    state, g, _ = step(state, _inputs(t=T0 + 0.2, pos=b, demand=Demand.HOLD), CFG)
    assert g.target_m == a
    state, g, _ = step(state, _inputs(t=T0 + 0.3, pos=b), CFG)
    assert state.hold_point_m is None and g.target_m != a
    _, g, _ = step(state, _inputs(t=T0 + 0.4, pos=b, demand=Demand.HOLD), CFG)
    assert g.target_m == b


def test_hold_over_a_moving_deck_keeps_tracking_it():
    """A world-fixed hold would leave a moving deck behind: with a valid feed, HOLD in
    APPROACH keeps tracking the deck (and, without one, holds the point)."""
    state = _state(P.APPROACH)
    off = (DECK[0] + 0.05, DECK[1], HOVER_Z)
    state, g, tr = step(state, _inputs(pos=off, demand=Demand.HOLD), CFG)
    assert tr is None and g.mode is GuidanceMode.TRACK_DECK and state.hold_point_m is None
    assert g.target_vel_mps == pytest.approx(DECK_V)
    _, g, _ = step(state, _inputs(t=T0 + 0.2, pos=off, demand=Demand.HOLD, deck=None,
                                  deck_vel=None), CFG)
    assert g.mode is GuidanceMode.HOLD_POINT


def test_descend_ramps_the_height_offset_down_from_the_entry_height():
    entry = (DECK[0], DECK[1], DECK[2] + 0.38)
    state = _state(P.APPROACH, since=0.0, gates_ok_since_s=0.0, last_t_s=0.0)
    state, g, tr = step(state, _inputs(t=0.3, pos=entry), CFG)
    assert tr is not None and tr.target is P.DESCEND
    assert state.descent_z_m == pytest.approx(0.38) and g.height_above_deck_m == 0.38
    state, g, _ = step(state, _inputs(t=0.4, pos=entry), CFG)
    assert g.mode is GuidanceMode.TRACK_DECK
    assert g.height_above_deck_m == pytest.approx(0.38 - 0.05)
    assert g.target_m == pytest.approx((DECK[0], DECK[1], DECK[2] + 0.33))
    assert g.target_vel_mps == pytest.approx((DECK_V[0], 0.0, -CFG.descend_speed_mps))
    # A HOLD demand freezes the ramp; it resumes afterwards and stops at the deck surface.
    state, g, _ = step(state, _inputs(t=0.6, pos=entry, demand=Demand.HOLD), CFG)
    assert state.descent_z_m == pytest.approx(0.33) and g.mode is GuidanceMode.TRACK_DECK
    assert g.height_above_deck_m == pytest.approx(0.33)
    assert g.target_vel_mps[2] == pytest.approx(DECK_V[2])  # frozen: no sink fed forward
    state, g, _ = step(state, _inputs(t=0.7, pos=entry), CFG)
    assert g.height_above_deck_m == pytest.approx(0.28)
    state, g, _ = step(state, _inputs(t=5.0, pos=entry), CFG)
    assert g.height_above_deck_m == 0.0 and g.target_vel_mps == DECK_V


def test_touchdown_idles_then_stops_once_then_idle():
    state = _state(P.DESCEND, since=0.0, last_t_s=0.0)
    state, g, tr = step(state, _inputs(t=0.1, pos=LOW), CFG)
    assert tr is not None and tr.target is P.TOUCHDOWN and g.mode is GuidanceMode.MOTORS_IDLE
    state, g, tr = step(state, _inputs(t=0.39, pos=LOW), CFG)
    assert tr is None and g.mode is GuidanceMode.MOTORS_IDLE
    state, g, tr = step(state, _inputs(t=0.4, pos=LOW), CFG)
    assert tr is not None and tr.target is P.LANDED and g.mode is GuidanceMode.STOP
    state, g, tr = step(state, _inputs(t=0.41, pos=LOW, airborne=False), CFG)
    assert tr is None and g.mode is GuidanceMode.IDLE and state.phase is P.LANDED


def test_abort_climbs_over_the_deck_or_blind_above_the_last_deck_height():
    state = _state(P.DESCEND, last_deck_z_m=DECK[2])
    low_off = (DECK[0] + 0.15, DECK[1], DECK[2] + 0.03)
    state, g, tr = step(state, _inputs(pos=low_off), CFG)
    assert tr is not None and tr.condition == "abort_horizontal" and state.aborts == 1
    assert g.mode is GuidanceMode.TRACK_DECK and g.height_above_deck_m == CFG.hover_height_m
    state, g, tr = step(state, _inputs(t=T0 + 0.2, pos=low_off, deck=None, deck_vel=None), CFG)
    assert tr is None and g.mode is GuidanceMode.HOLD_POINT
    assert g.target_m == pytest.approx((low_off[0], low_off[1], HOVER_Z))


def test_land_in_place_descends_at_its_rate_where_it_started():
    start = (0.7, -0.4, 1.0)
    state, g, tr = step(_state(P.APPROACH, since=0.0, last_t_s=0.0),
                        _inputs(t=1.0, pos=start, demand=Demand.LAND_IN_PLACE, floor=0.1), CFG)
    assert tr is not None and tr.target is P.LAND_IN_PLACE
    assert state.takeoff_xy_m == (0.7, -0.4) and state.descent_z_m == pytest.approx(0.9)
    assert g.mode is GuidanceMode.HOLD_POINT and g.target_m == pytest.approx(start)
    state, g, _ = step(state, _inputs(t=2.0, pos=(0.8, -0.3, 0.8), floor=0.1), CFG)
    assert g.target_m == pytest.approx((0.7, -0.4, 0.1 + 0.9 - CFG.land_in_place_speed_mps))
    assert g.target_vel_mps == pytest.approx((0.0, 0.0, -CFG.land_in_place_speed_mps))
    state, g, _ = step(state, _inputs(t=10.0, pos=(0.8, -0.3, 0.5), floor=0.1), CFG)
    assert g.target_m == pytest.approx((0.7, -0.4, 0.1)) and g.target_vel_mps == (0, 0, 0)
    state, g, tr = step(state, _inputs(t=10.1, pos=(0.8, -0.3, 0.12), floor=0.1), CFG)
    assert tr is not None and tr.condition == "on_ground" and g.mode is GuidanceMode.STOP


def test_land_in_place_waits_for_the_floor_to_stop_the_vehicle():
    # A latency-compensated estimate reaches the floor while the vehicle still sinks at the
    # land-in-place rate: cutting the motors then drops it (seen on the SITL: 4-7 cm, 1 m/s).
    state = _state(P.LAND_IN_PLACE, since=0.0, last_t_s=0.9, takeoff_xy_m=(0.0, 0.0),
                   descent_z_m=0.0)
    sinking = (0.0, 0.0, -CFG.land_in_place_speed_mps)
    _, _, tr = step(state, _inputs(t=1.0, pos=(0.0, 0.0, 0.01), vel=sinking), CFG)
    assert tr is None, "still sinking: not down yet"
    _, _, tr = step(state, _inputs(t=1.0, pos=(0.0, 0.0, 0.01), vel=(0.0, 0.0, -0.02)), CFG)
    assert tr is not None and tr.target is P.LANDED and tr.condition == "on_ground"


@pytest.mark.parametrize("phase", [P.PREFLIGHT, P.LANDED, P.STOPPED])
def test_ground_phases_are_idle(phase):
    _, g, _ = step(_state(phase), _inputs(ok=False), CFG)
    assert g.mode is GuidanceMode.IDLE and g.target_m is None


# --- Scripted missions ------------------------------------------------------------------------

class _Follower:
    """A point-mass that flies the guidance: velocity feedforward plus P on position."""

    def __init__(self, pos):
        self.pos, self.vel = list(pos), [0.0, 0.0, 0.0]

    def fly(self, g, dt):
        if g.mode in (GuidanceMode.HOLD_POINT, GuidanceMode.TRACK_DECK):
            v = [g.target_vel_mps[i] + 5.0 * (g.target_m[i] - self.pos[i]) for i in range(3)]
            n = math.hypot(*v)
            self.vel = [x * min(1.0, 1.5 / n) for x in v] if n > 0 else v
        else:
            self.vel = [0.0, 0.0, 0.0]
        self.pos = [p + v * dt for p, v in zip(self.pos, self.vel, strict=True)]


def test_scripted_mission_takes_off_approaches_descends_and_lands():
    dt, deck0, deck_v = 0.01, (0.5, 0.2, 0.3), (0.3, 0.0, 0.0)
    vehicle, state = _Follower((0.0, 0.0, 0.0)), initial_state(0.0)
    log, modes = [], []
    for k in range(600):
        t = k * dt
        deck = (deck0[0] + deck_v[0] * t, deck0[1], deck0[2])
        inputs = MissionInputs(t, tuple(vehicle.pos), tuple(vehicle.vel), 0.01, deck, deck_v,
                               0.0, True, Demand.NONE, state.phase in (P.TAKEOFF, P.APPROACH,
                                                                        P.DESCEND))
        state, g, tr = step(state, inputs, CFG)
        modes.append(g.mode)
        if tr is not None:
            log.append(tr)
        vehicle.fly(g, dt)
    assert [(tr.source, tr.target, tr.condition) for tr in log] == [
        (P.PREFLIGHT, P.TAKEOFF, "preflight_ok"),
        (P.TAKEOFF, P.APPROACH, "takeoff_reached"),
        (P.APPROACH, P.DESCEND, "gates_held"),
        (P.DESCEND, P.TOUCHDOWN, "touchdown_height"),
        (P.TOUCHDOWN, P.LANDED, "idle_elapsed"),
    ]
    descend, touchdown, landed = log[2].t_s, log[3].t_s, log[4].t_s
    # The reference ramps from the hover height to the wait height at descend_speed, then to
    # the touchdown height at final_descend_speed; the follower lags a little.
    c = CFG
    ramp = (c.hover_height_m - c.wait_height_m) / c.descend_speed_mps \
        + (c.wait_height_m - c.touchdown_height_m) / c.final_descend_speed_mps
    assert ramp - 1e-6 <= touchdown - descend <= ramp + 0.16
    assert landed - touchdown == pytest.approx(CFG.touchdown_idle_s)
    assert modes.count(GuidanceMode.STOP) == 1 and modes[-1] is GuidanceMode.IDLE
    assert state.phase is P.LANDED and state.aborts == 0
    assert horizontal_error(vehicle.pos, (deck0[0] + deck_v[0] * touchdown, deck0[1])) < 0.03


def test_aborts_are_counted_until_the_mission_lands_in_place():
    far_low = (DECK[0] + 0.15, DECK[1], DECK[2] + 0.2)  # beyond the high abort gate too
    state = _state(P.DESCEND, since=0.0, last_t_s=0.0)
    conditions = []
    t = 0.0
    for attempt in range(1, CFG.max_aborts + 2):
        t += 0.1
        state, _, tr = step(state, _inputs(t=t, pos=far_low), CFG)
        conditions.append(tr.condition)
        assert state.phase is P.ABORT and state.aborts == attempt
        t += 0.1
        state, _, tr = step(state, _inputs(t=t), CFG)
        conditions.append(tr.condition)
        if attempt <= CFG.max_aborts:
            assert state.phase is P.APPROACH
            state = replace(state, phase=P.DESCEND, descent_z_m=0.2)  # re-descend
    assert conditions == ["abort_horizontal", "back_at_hover"] * CFG.max_aborts + [
        "abort_horizontal", "aborts_exhausted"]
    assert state.phase is P.LAND_IN_PLACE and state.aborts == CFG.max_aborts + 1


def test_zero_max_aborts_lands_in_place_after_the_first_abort():
    config = CFG.with_(max_aborts=0)
    state, _, _ = step(_state(P.DESCEND), _inputs(pos=FAR_OFF), config)
    state, _, tr = step(state, _inputs(t=T0 + 0.2), config)
    assert tr is not None and tr.condition == "aborts_exhausted"


def test_initial_state():
    s = initial_state(3.5)
    assert (s.phase, s.phase_since_s, s.aborts, s.gates_ok_since_s) == (P.PREFLIGHT, 3.5, 0, None)
    assert s.takeoff_xy_m is None and s.descent_z_m is None and s.hold_point_m is None


# --- Geometry ---------------------------------------------------------------------------------

@pytest.mark.parametrize(("vehicle", "deck", "heading", "expected"), [
    ((1.0, 0.0), (0.0, 0.0), 0.0, (1.0, 0.0)),
    ((1.0, 0.0), (0.0, 0.0), math.pi / 2, (0.0, -1.0)),  # deck faces north: east is its right
    ((0.0, 1.0), (0.0, 0.0), math.pi / 2, (1.0, 0.0)),
    ((2.0, 3.0), (1.0, 2.0), math.pi / 4, (math.sqrt(2.0), 0.0)),
    ((0.0, 0.0), (1.0, 0.0), math.pi, (1.0, 0.0)),  # behind a deck facing west is ahead of it
])
def test_deck_frame_offset(vehicle, deck, heading, expected):
    assert deck_frame_offset(vehicle, deck, heading) == pytest.approx(expected, abs=1e-12)


def test_horizontal_helpers_ignore_the_vertical():
    assert horizontal_error((3.0, 4.0, 9.0), (0.0, 0.0, -2.0)) == pytest.approx(5.0)
    assert relative_speed((1.0, 1.0, -0.5), (1.0, 0.0, 0.0)) == pytest.approx(1.0)


# --- Configuration ----------------------------------------------------------------------------

@pytest.mark.parametrize(("field", "value"), [
    ("hover_height_m", 0.0),
    ("hover_height_m", -0.4),
    ("takeoff_tolerance_m", math.nan),
    ("descend_speed_mps", math.inf),
    ("gate_hold_s", -0.1),
    ("preflight_timeout_s", "10"),
    ("max_aborts", -1),
    ("max_aborts", 1.5),
    ("max_aborts", True),
    ("land_in_place_speed_mps", 0.0),
])
def test_config_error_names_the_field(field, value):
    with pytest.raises(ConfigError, match=rf"MissionConfig\.{field}\b"):
        MissionConfig(**{field: value})


@pytest.mark.parametrize(("changes", "lower", "upper"), [
    ({"touchdown_height_m": 0.5}, "touchdown_height_m", "hover_height_m"),
    ({"contact_height_m": 0.09}, "contact_height_m", "wait_height_m"),
    ({"contact_speed_mps": 0.4}, "contact_speed_mps", "final_descend_speed_mps"),
    ({"gate_horizontal_m": 0.06}, "gate_horizontal_m", "abort_horizontal_m"),
    ({"abort_rel_speed_mps": 0.1}, "gate_rel_speed_mps", "abort_rel_speed_mps"),
])
def test_config_error_names_both_fields_of_an_inverted_pair(changes, lower, upper):
    with pytest.raises(ConfigError, match=rf"MissionConfig\.{lower}.*MissionConfig\.{upper}"):
        MissionConfig(**changes)


def test_zero_durations_are_allowed_where_they_mean_at_once():
    c = MissionConfig(gate_hold_s=0.0, touchdown_idle_s=0.0, land_in_place_min_s=0.0,
                      max_aborts=0)
    _, _, tr = step(_state(P.APPROACH), _inputs(), c)
    assert tr is not None and tr.condition == "gates_held"


def test_abort_gate_is_looser_above_the_wait_height():
    """A miss that cannot touch down yet (above the wait height) aborts only past the high
    gate; near the deck the strict gate applies."""
    off = 0.5 * (CFG.abort_horizontal_m + CFG.abort_horizontal_high_m)
    high = (DECK[0] + off, DECK[1], DECK[2] + CFG.wait_height_m + 0.1)
    low = (DECK[0] + off, DECK[1], DECK[2] + 0.5 * CFG.wait_height_m)
    _, _, tr = step(_state(P.DESCEND), _inputs(pos=high), CFG)
    assert tr is None
    _, _, tr = step(_state(P.DESCEND), _inputs(pos=low), CFG)
    assert tr is not None and tr.condition == "abort_horizontal"


def test_descent_waits_above_a_turning_deck_and_goes_on_when_calm():
    config = CFG
    waiting = _state(P.DESCEND, descent_z_m=config.wait_height_m, last_t_s=T0)
    pos = (DECK[0], DECK[1], DECK[2] + config.wait_height_m)
    turning = replace(_inputs(pos=pos), deck_acc_mps2=config.touchdown_max_deck_acc_mps2 + 1)
    state, g, tr = step(waiting, turning, config)
    assert tr is None and state.descent_z_m == pytest.approx(config.wait_height_m)
    assert g.target_vel_mps[2] == pytest.approx(DECK_V[2])  # no sink while waiting
    calm = replace(turning, deck_acc_mps2=0.5)
    state, g, _ = step(waiting, calm, config)
    expected = config.wait_height_m - config.final_descend_speed_mps * 0.1
    assert state.descent_z_m == pytest.approx(expected)
    # Never touch down over a turning deck, however low.
    low = replace(turning, vehicle_pos_m=(DECK[0], DECK[1], DECK[2] + 0.005))
    _, _, tr = step(_state(P.DESCEND, descent_z_m=0.0), low, config)
    assert tr is None
    _, _, tr = step(_state(P.DESCEND, descent_z_m=0.0), replace(low, deck_acc_mps2=0.5), config)
    assert tr is not None and tr.target is P.TOUCHDOWN


def test_relative_speed_gate_is_looser_above_the_wait_height():
    fast = (DECK_V[0] + 0.5 * (CFG.abort_rel_speed_mps + CFG.abort_rel_speed_high_mps), 0, 0)
    high = (DECK[0], DECK[1], DECK[2] + CFG.wait_height_m + 0.1)
    low = (DECK[0], DECK[1], DECK[2] + 0.5 * CFG.wait_height_m)
    _, _, tr = step(_state(P.DESCEND), _inputs(pos=high, vel=fast), CFG)
    assert tr is None
    _, _, tr = step(_state(P.DESCEND), _inputs(pos=low, vel=fast), CFG)
    assert tr is not None and tr.condition == "abort_rel_speed"


def test_takeoff_that_never_settles_lands_in_place_and_says_why():
    """A vehicle that sags below the takeoff tolerance (heavier than its file) lands where it
    is after takeoff_timeout_s instead of hovering on."""
    sagging = (DECK[0], DECK[1], HOVER_Z - CFG.takeoff_tolerance_m - 0.002)
    state = _state(P.TAKEOFF)
    early, _, _ = step(state, _inputs(t=T0 + CFG.takeoff_timeout_s - 0.1, pos=sagging), CFG)
    assert early.phase is P.TAKEOFF
    late, _, transition = step(state, _inputs(t=T0 + CFG.takeoff_timeout_s, pos=sagging), CFG)
    assert late.phase is P.LAND_IN_PLACE
    assert transition is not None and transition.condition == "takeoff_timeout"
    settled, _, _ = step(state, _inputs(t=T0 + CFG.takeoff_timeout_s), CFG)
    assert settled.phase is P.APPROACH


@pytest.mark.parametrize(("deck_vel", "offset", "clear"), [
    ((1.0, 0.0, 0.0), (0.04, 0.0), True),     # 4 cm along a 20 cm deck
    ((1.0, 0.0, 0.0), (0.0, 0.04), False),    # 4 cm across a 10 cm one: off its edge soon
    ((1.0, 0.0, 0.0), (0.02, 0.025), True),
    ((0.0, 1.0, 0.0), (0.04, 0.0), False),    # travelling north: x is across
    ((0.0, -1.0, 0.0), (0.0, 0.04), True),
    ((0.05, 0.0, 0.0), (0.04, 0.0), False),   # too slow for a heading: radially
    ((0.05, 0.0, 0.0), (0.0, 0.025), True),
    ((1.0, 0.0, 0.0), (0.05, 0.0), False),    # the radial gate still holds
])
def test_the_final_gate_is_narrower_across_the_deck_than_along_it(deck_vel, offset, clear):
    from flightctl.mission.table import final_descent_clear

    pos = (DECK[0] + offset[0], DECK[1] + offset[1], DECK[2] + 0.05)
    inputs = _inputs(pos=pos, deck_vel=deck_vel, vel=deck_vel)
    assert final_descent_clear(inputs, CFG) is clear


def test_a_vehicle_short_of_climb_descends_only_over_a_deck_it_can_follow():
    gates_held_at = T0 + CFG.gate_hold_s + 0.05
    approach = _state(P.APPROACH, gates_ok_since_s=T0)
    strong = replace(_inputs(t=gates_held_at), climb_mps2=3.5, follow_acc_mps2=12.0,
                     deck_acc_mps2=None)
    _, _, tr = step(approach, strong, CFG)
    assert tr is not None and tr.condition == "gates_held"   # any deck: it can climb out
    weak = replace(strong, climb_mps2=CFG.turn_descent_min_climb_mps2 - 0.1,
                   follow_acc_mps2=4.9)
    for turning in (8.0, math.inf, None):     # a turn seen or ahead; not yet watched long
        state, _, tr = step(approach, replace(weak, deck_acc_mps2=turning), CFG)
        assert tr is None and state.gates_ok_since_s is None, turning
    _, _, tr = step(approach, replace(weak, deck_acc_mps2=0.3), CFG)
    assert tr is not None and tr.condition == "gates_held"
    # Unknown thrust (motor commands): the gates are the ordinary ones.
    unknown = replace(weak, climb_mps2=None, follow_acc_mps2=None, deck_acc_mps2=None)
    _, _, tr = step(approach, unknown, CFG)
    assert tr is not None and tr.condition == "gates_held"
