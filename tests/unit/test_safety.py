import itertools
import math
from dataclasses import replace

import pytest

from flightctl.errors import ConfigError
from flightctl.mission import Demand
from flightctl.safety import (
    SafetyAction,
    SafetyConfig,
    SafetyEvent,
    SafetyInputs,
    SafetyMonitor,
    evaluate,
    override_attitude_setpoint,
    preflight_checks,
    to_demand,
)

A = SafetyAction
CFG = SafetyConfig()


def _inputs(**changes):
    """Healthy, airborne, ready: no rule fires and every preflight check passes."""
    base = SafetyInputs(
        t_s=0.0, telemetry_age_s=0.01, telemetry_finite=True, telemetry_frozen_s=0.0,
        platform_age_s=0.05, battery_v=3.9, low_power_flag=False, tumbled=False, crashed=False,
        locked=False, vehicle_pos_m=(0.5, -0.5, 0.6), solver_failures_in_row=0,
        operator_stop=False, airborne=True, link_ok=True, params_verified=True,
        position_std_m=0.01, takeoff_plan_ok=True)
    return replace(base, **changes)


# --- Rules ------------------------------------------------------------------------------------

@pytest.mark.parametrize(("changes", "nonfinite_s", "action", "reasons"), [
    ({}, 0.0, A.NONE, ()),
    ({"telemetry_age_s": 0.1}, 0.0, A.NONE, ()),
    ({"telemetry_age_s": 0.15}, 0.0, A.HOLD, ("telemetry_stale_100ms",)),
    ({"telemetry_age_s": 0.35}, 0.0, A.LAND_IN_PLACE,
     ("telemetry_stale_300ms", "telemetry_stale_100ms")),
    ({"telemetry_age_s": math.inf}, 0.0, A.LAND_IN_PLACE,
     ("telemetry_stale_300ms", "telemetry_stale_100ms")),
    ({"telemetry_age_s": math.nan}, 0.0, A.LAND_IN_PLACE,
     ("telemetry_stale_300ms", "telemetry_stale_100ms")),
    ({"telemetry_finite": False}, 0.0, A.HOLD, ("telemetry_nonfinite",)),
    ({"telemetry_finite": False}, 0.3, A.HOLD, ("telemetry_nonfinite",)),
    ({"telemetry_finite": False}, 0.31, A.LAND_IN_PLACE,
     ("telemetry_nonfinite_300ms", "telemetry_nonfinite")),
    ({}, 5.0, A.NONE, ()),  # a duration without non-finite telemetry means nothing
    ({"telemetry_frozen_s": 0.07}, 0.0, A.NONE, ()),
    ({"telemetry_frozen_s": 0.08}, 0.0, A.HOLD, ("telemetry_frozen_70ms",)),
    ({"telemetry_frozen_s": 0.35}, 0.0, A.LAND_IN_PLACE,
     ("telemetry_frozen_300ms", "telemetry_frozen_70ms")),
    ({"platform_age_s": 0.6}, 0.0, A.HOLD, ("platform_stale_500ms",)),
    ({"platform_age_s": math.inf}, 0.0, A.LAND_IN_PLACE,
     ("platform_stale_2000ms", "platform_stale_500ms")),
    ({"battery_v": 3.19}, 0.0, A.LAND_IN_PLACE, ("battery_low",)),
    ({"battery_v": 3.2}, 0.0, A.NONE, ()),
    ({"low_power_flag": True}, 0.0, A.LAND_IN_PLACE, ("low_power",)),
    ({"vehicle_pos_m": (30.1, 0.0, 1.0)}, 0.0, A.LAND_IN_PLACE, ("geofence",)),
    ({"vehicle_pos_m": (0.0, -30.1, 1.0)}, 0.0, A.LAND_IN_PLACE, ("geofence",)),
    ({"vehicle_pos_m": (0.0, 0.0, -0.4)}, 0.0, A.LAND_IN_PLACE, ("geofence",)),
    ({"vehicle_pos_m": (0.0, 0.0, 2.6)}, 0.0, A.LAND_IN_PLACE, ("geofence",)),
    ({"vehicle_pos_m": (math.nan, 0.0, 1.0)}, 0.0, A.NONE, ()),  # left to the non-finite rule
    ({"solver_failures_in_row": 2}, 0.0, A.NONE, ()),
    ({"solver_failures_in_row": 3}, 0.0, A.HOLD, ("solver_failures_3",)),
    ({"solver_failures_in_row": 20}, 0.0, A.LAND_IN_PLACE,
     ("solver_failures_20", "solver_failures_3")),
    ({"tumbled": True}, 0.0, A.STOP, ("tumbled",)),
    ({"crashed": True}, 0.0, A.STOP, ("crashed",)),
    ({"locked": True}, 0.0, A.STOP, ("locked",)),
    ({"operator_stop": True}, 0.0, A.EMERGENCY_STOP, ("operator_stop",)),
    ({"operator_land": True}, 0.0, A.LAND_IN_PLACE, ("operator_land",)),
    ({"operator_land": True, "operator_stop": True}, 0.0, A.EMERGENCY_STOP,
     ("operator_stop", "operator_land")),
    ({"link_ok": False, "params_verified": False}, 0.0, A.NONE, ()),
    # in the air a large estimate uncertainty is the positioning gone: land while the onboard
    # filter's dead reckoning still holds; inf is stale telemetry's (its own rules)
    ({"position_std_m": 0.11}, 0.0, A.LAND_IN_PLACE, ("position_uncertain",)),
    ({"position_std_m": 0.1}, 0.0, A.NONE, ()),
    ({"position_std_m": math.inf}, 0.0, A.NONE, ()),
    ({"positioning_age_s": 0.2}, 0.0, A.NONE, ()),
    ({"positioning_age_s": 0.21}, 0.0, A.LAND_IN_PLACE, ("positioning_stale_200ms",)),
    ({"positioning_age_s": math.nan}, 0.0, A.LAND_IN_PLACE, ("positioning_stale_200ms",)),
])
def test_each_rule_alone(changes, nonfinite_s, action, reasons):
    assert evaluate(_inputs(**changes), CFG, nonfinite_s=nonfinite_s) == (action, reasons)


@pytest.mark.parametrize("changes", [
    {"tumbled": True}, {"crashed": True}, {"locked": True}, {"telemetry_age_s": math.inf},
    {"platform_age_s": math.inf}, {"battery_v": 3.0}, {"low_power_flag": True},
    {"vehicle_pos_m": (9.0, 9.0, 9.0)}, {"telemetry_finite": False},
    {"position_std_m": 5.0}, {"positioning_age_s": math.inf},
    {"solver_failures_in_row": 50},
])
def test_on_the_ground_only_the_operator_counts(changes):
    assert evaluate(_inputs(airborne=False, **changes), CFG) == (A.NONE, ())
    assert evaluate(_inputs(airborne=False, operator_stop=True, **changes), CFG) == (
        A.EMERGENCY_STOP, ("operator_stop",))
    # the first Ctrl-C on the ground ends the mission without latching the e-stop
    assert evaluate(_inputs(airborne=False, operator_land=True, **changes), CFG) == (
        A.STOP, ("operator_land",))


FAULTS = {  # one fault per severity level
    A.HOLD: {"platform_age_s": 1.0},
    A.LAND_IN_PLACE: {"battery_v": 3.0},
    A.STOP: {"tumbled": True},
    A.EMERGENCY_STOP: {"operator_stop": True},
}


@pytest.mark.parametrize("levels", [c for n in range(2, 5) for c in
                                    itertools.combinations(list(FAULTS), n)],
                         ids=lambda c: "+".join(a.name for a in c))
def test_the_most_severe_action_wins_and_every_reason_is_kept(levels):
    changes = {k: v for level in levels for k, v in FAULTS[level].items()}
    action, reasons = evaluate(_inputs(**changes), CFG)
    assert action is max(levels, key=lambda a: a.value)
    assert len(reasons) == len(levels)
    singles = [evaluate(_inputs(**FAULTS[level]), CFG) for level in levels]
    # Most severe first.
    assert list(reasons) == [r for _, (r,) in sorted(singles, key=lambda s: -s[0].value)]


def test_severity_rank_of_actions_and_demands():
    assert [a.value for a in (A.NONE, A.HOLD, A.LAND_IN_PLACE, A.STOP, A.EMERGENCY_STOP)] == [
        0, 1, 2, 3, 4]
    assert [to_demand(a) for a in A] == [Demand.NONE, Demand.HOLD, Demand.LAND_IN_PLACE,
                                         Demand.STOP, Demand.STOP]


def test_reason_codes_follow_the_configured_thresholds():
    c = CFG.with_(telemetry_hold_s=0.05, telemetry_land_s=0.25)
    assert evaluate(_inputs(telemetry_age_s=0.3), c)[1] == (
        "telemetry_stale_250ms", "telemetry_stale_50ms")


# --- Preflight --------------------------------------------------------------------------------

@pytest.mark.parametrize(("changes", "failed"), [
    ({}, []),
    ({"link_ok": False}, ["link"]),
    ({"telemetry_age_s": math.inf}, ["telemetry"]),
    ({"telemetry_finite": False}, ["telemetry"]),
    ({"battery_v": 3.69}, ["battery"]),
    ({"battery_v": math.nan}, ["battery"]),
    ({"position_std_m": 0.11}, ["estimator_variance"]),
    ({"position_std_m": math.nan}, ["estimator_variance"]),
    ({"platform_age_s": math.inf}, ["platform_feed"]),
    ({"params_verified": False}, ["params_verified"]),
    ({"locked": True}, ["supervisor"]),
    ({"vehicle_pos_m": (31.0, 0.0, 0.0)}, ["geofence"]),
    ({"vehicle_pos_m": (0.0, math.nan, 0.0)}, ["geofence"]),
    ({"takeoff_plan_ok": False}, ["takeoff_plan"]),
    ({"link_ok": False, "battery_v": 3.5, "params_verified": False},
     ["link", "battery", "params_verified"]),
])
def test_preflight_checks(changes, failed):
    assert preflight_checks(_inputs(airborne=False, **changes), CFG) == failed


# --- Monitor ----------------------------------------------------------------------------------

def _reasons(events):
    return [e.reason for e in events]


def test_hold_relaxes_when_its_cause_clears_and_events_mark_only_changes():
    m = SafetyMonitor(CFG)
    assert m.update(_inputs(t_s=0.0)) == (A.NONE, [])
    assert m.update(_inputs(t_s=0.1, telemetry_age_s=0.15)) == (
        A.HOLD, [SafetyEvent(0.1, A.HOLD, "telemetry_stale_100ms")])
    assert m.update(_inputs(t_s=0.2, telemetry_age_s=0.2)) == (A.HOLD, [])
    assert m.update(_inputs(t_s=0.3)) == (
        A.NONE, [SafetyEvent(0.3, A.NONE, "telemetry_stale_100ms_cleared")])
    assert m.update(_inputs(t_s=0.4)) == (A.NONE, [])
    assert m.latched == frozenset()


def test_land_in_place_latches_after_its_cause_clears():
    m = SafetyMonitor(CFG.with_(battery_filter_s=0.0))
    action, events = m.update(_inputs(t_s=0.0, battery_v=3.1))
    assert action is A.LAND_IN_PLACE and _reasons(events) == ["battery_low"]
    action, events = m.update(_inputs(t_s=0.1, battery_v=3.9))
    assert action is A.LAND_IN_PLACE and events == [] and m.reasons == ("battery_low",)
    # A HOLD reason on top comes and goes; the latched action stays.
    action, events = m.update(_inputs(t_s=0.2, battery_v=3.9, platform_age_s=1.0))
    assert action is A.LAND_IN_PLACE and _reasons(events) == ["platform_stale_500ms"]
    assert m.reasons == ("battery_low", "platform_stale_500ms")
    action, events = m.update(_inputs(t_s=0.3, battery_v=3.9))
    assert action is A.LAND_IN_PLACE and _reasons(events) == ["platform_stale_500ms_cleared"]
    # On the ground the latch still holds.
    assert m.update(_inputs(t_s=9.0, airborne=False))[0] is A.LAND_IN_PLACE


def test_stop_latches_and_escalates_over_a_latched_land():
    m = SafetyMonitor(CFG)
    m.update(_inputs(t_s=0.0, low_power_flag=True))
    action, events = m.update(_inputs(t_s=0.1, tumbled=True))
    assert action is A.STOP and events == [SafetyEvent(0.1, A.STOP, "tumbled")]
    assert m.update(_inputs(t_s=0.2, airborne=False)) == (A.STOP, [])
    assert m.latched == {"low_power", "tumbled"} and m.reasons == ("tumbled", "low_power")


def test_nonfinite_telemetry_holds_at_once_and_lands_if_it_persists():
    m = SafetyMonitor(CFG)
    steps = [(0.0, False), (0.2, False), (0.3, False), (0.31, False), (0.4, True)]
    got = [m.update(_inputs(t_s=t, telemetry_finite=finite)) for t, finite in steps]
    assert [a for a, _ in got] == [A.HOLD, A.HOLD, A.HOLD, A.LAND_IN_PLACE, A.LAND_IN_PLACE]
    assert [_reasons(e) for _, e in got] == [
        ["telemetry_nonfinite"], [], [], ["telemetry_nonfinite_300ms"],
        ["telemetry_nonfinite_cleared"]]
    assert m.reasons == ("telemetry_nonfinite_300ms",)


def test_a_nonfinite_spell_that_ends_early_restarts_the_clock():
    m = SafetyMonitor(CFG)
    for t, finite in [(0.0, False), (0.2, False), (0.25, True), (0.3, False), (0.5, False)]:
        action, _ = m.update(_inputs(t_s=t, telemetry_finite=finite))
    assert action is A.HOLD  # 0.2 s + 0.2 s, never 0.3 s in one spell


def test_battery_is_filtered_so_a_sag_does_not_land_but_a_low_battery_does():
    m = SafetyMonitor(CFG)  # 1 s time constant
    t = 0.0
    for k in range(100):
        t = k * 0.01
        action, _ = m.update(_inputs(t_s=t, battery_v=2.9 if 40 <= k < 45 else 3.9))
        assert action is A.NONE
    # Sustained 3.0 V from 3.9 V crosses 3.2 V after tau ln(0.9 / 0.2) = 1.5 s.
    crossed = None
    for k in range(1, 300):
        action, events = m.update(_inputs(t_s=t + k * 0.01, battery_v=3.0))
        if events:
            crossed = k * 0.01
            assert action is A.LAND_IN_PLACE and _reasons(events) == ["battery_low"]
            break
    assert crossed is not None and 1.3 < crossed < 1.7
    assert m.battery_v is not None and m.battery_v < 3.2


def test_a_nonfinite_battery_sample_does_not_poison_the_filter():
    m = SafetyMonitor(CFG)
    m.update(_inputs(t_s=0.0, battery_v=3.9))
    m.update(_inputs(t_s=0.01, battery_v=math.nan))
    assert m.battery_v == 3.9


# --- Final override ---------------------------------------------------------------------------

ANGLES = [-1.5, -0.61, -0.6, -0.3, 0.0, 0.2, 0.45, 0.59, 0.8, math.nan, math.inf]
RATES = [-3.0, 0.0, 1.0, math.nan]
THRUSTS = [-0.1, 0.0, 0.2, 0.5, math.nan, -math.inf]


def test_override_never_adds_authority():
    checked = 0
    for roll, pitch, yaw, thrust, action in itertools.product(ANGLES, ANGLES, RATES, THRUSTS, A):
        out = override_attitude_setpoint(roll, pitch, yaw, thrust, action, CFG,
                                         fallback_thrust_n=0.27)
        given = (roll, pitch, yaw, thrust)
        got = (out.roll_rad, out.pitch_rad, out.yaw_rate_rads, out.thrust_n)
        assert all(math.isfinite(v) for v in got)
        assert math.hypot(out.roll_rad, out.pitch_rad) <= CFG.max_tilt_rad + 1e-12
        assert out.thrust_n >= 0.0
        for g, o in zip(given[:3], got[:3], strict=True):
            if math.isfinite(g):
                assert abs(o) <= abs(g)
        if math.isfinite(thrust):
            assert out.thrust_n <= max(thrust, 0.0)
        else:
            assert out.thrust_n <= 0.27
        if action in (A.STOP, A.EMERGENCY_STOP):
            assert got == (0.0, 0.0, 0.0, 0.0)
        assert out.changed is (given != got or not all(math.isfinite(v) for v in given))
        checked += 1
    assert checked == len(ANGLES) ** 2 * len(RATES) * len(THRUSTS) * len(A)


@pytest.mark.parametrize("action", [A.NONE, A.HOLD, A.LAND_IN_PLACE])
def test_override_passes_a_safe_setpoint_through(action):
    out = override_attitude_setpoint(0.1, -0.2, 0.5, 0.3, action, CFG)
    assert tuple(out) == (0.1, -0.2, 0.5, 0.3, False)


def test_override_scales_tilt_back_along_its_direction():
    out = override_attitude_setpoint(0.6, 0.8, 0.0, 0.3, A.NONE, CFG)   # norm 1 rad
    m = CFG.max_tilt_rad
    assert (out.roll_rad, out.pitch_rad) == pytest.approx((0.6 * m, 0.8 * m))
    assert out.thrust_n == 0.3 and out.changed
    true_tilt = math.acos(math.cos(out.roll_rad) * math.cos(out.pitch_rad))
    assert true_tilt <= CFG.max_tilt_rad


def test_override_levels_a_nonfinite_attitude_and_keeps_a_finite_thrust():
    out = override_attitude_setpoint(math.nan, 0.1, 0.2, 0.3, A.NONE, CFG)
    assert tuple(out) == (0.0, 0.0, 0.0, 0.3, True)
    out = override_attitude_setpoint(0.1, 0.1, 0.0, math.nan, A.HOLD, CFG)
    assert tuple(out) == (0.1, 0.1, 0.0, 0.0, True)  # no fallback given: motors off
    out = override_attitude_setpoint(0.1, 0.1, 0.0, math.nan, A.HOLD, CFG, fallback_thrust_n=0.27)
    assert out.thrust_n == 0.27


@pytest.mark.parametrize("action", [A.STOP, A.EMERGENCY_STOP])
def test_override_stops(action):
    assert tuple(override_attitude_setpoint(0.1, 0.0, 0.0, 0.3, action, CFG)) == (
        0.0, 0.0, 0.0, 0.0, True)
    assert override_attitude_setpoint(0.0, 0.0, 0.0, 0.0, action, CFG).changed is False


# --- Configuration ----------------------------------------------------------------------------

@pytest.mark.parametrize(("field", "value"), [
    ("telemetry_hold_s", 0.0),
    ("telemetry_land_s", -1.0),
    ("platform_land_s", math.inf),
    ("battery_land_v", math.nan),
    ("battery_filter_s", -0.5),
    ("max_position_std_m", "0.1"),
    ("frozen_telemetry_s", 0.0),
    ("max_tilt_rad", 1.6),
    ("geofence_min_m", (0.0, 0.0)),
    ("geofence_max_m", (1.0, math.nan, 1.0)),
    ("solver_failures_hold", 0),
    ("solver_failures_land", 2.5),
])
def test_config_error_names_the_field(field, value):
    with pytest.raises(ConfigError, match=rf"SafetyConfig\.{field}\b"):
        SafetyConfig(**{field: value})


@pytest.mark.parametrize(("changes", "lower", "upper"), [
    ({"telemetry_hold_s": 0.3}, "telemetry_hold_s", "telemetry_land_s"),
    ({"frozen_telemetry_s": 0.4}, "frozen_telemetry_s", "telemetry_land_s"),
    ({"platform_land_s": 0.4}, "platform_hold_s", "platform_land_s"),
    ({"battery_land_v": 3.8}, "battery_land_v", "battery_preflight_v"),
    ({"solver_failures_land": 3}, "solver_failures_hold", "solver_failures_land"),
    ({"geofence_min_m": (-5.0, 31.0, -0.1)}, r"geofence_min_m\[1\]", r"geofence_max_m\[1\]"),
])
def test_config_error_names_both_fields_of_an_inverted_pair(changes, lower, upper):
    with pytest.raises(ConfigError, match=rf"SafetyConfig\.{lower}.*SafetyConfig\.{upper}"):
        SafetyConfig(**changes)


def test_the_default_tilt_bound_admits_the_paper_ellipse_end_at_1_mps():
    """Curvature 8 /m at the major-axis ends: 8 m/s^2 sideways at 1 m/s needs 39 deg of tilt,
    which the override must pass unchanged (0.6 rad cut it, and the drone fell behind)."""
    need = math.atan2(8.0 * 1.0 ** 2, 9.81)
    out = override_attitude_setpoint(need, 0.0, 0.0, 0.4, A.NONE, SafetyConfig())
    assert not out.changed and out.roll_rad == need


def test_every_preflight_check_tells_the_bench_what_is_missing():
    from flightctl.safety.rules import PREFLIGHT_HINTS

    nothing = _inputs(airborne=False, link_ok=False, telemetry_finite=False, battery_v=3.0,
                      position_std_m=100.0, platform_age_s=math.inf, params_verified=False,
                      positioning_age_s=math.inf,
                      tumbled=True, vehicle_pos_m=(math.nan,) * 3, takeoff_plan_ok=False)
    failed = preflight_checks(nothing, CFG)
    assert sorted(failed) == sorted(PREFLIGHT_HINTS)
    assert "positioning system" in PREFLIGHT_HINTS["estimator_variance"]
    assert "mocap" in PREFLIGHT_HINTS["positioning"]
    assert "no platform fix" in PREFLIGHT_HINTS["platform_feed"]
