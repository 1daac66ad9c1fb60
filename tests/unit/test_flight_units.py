"""Flight-stack pieces on their own: platform estimators, the attitude MPC, identification,
the landing definition, link-edge units, and the loop's failure handling."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
import pytest

from flightctl.control.attitude_mpc import AttitudeLoopModel, AttitudeMpc, AttitudeMpcConfig
from flightctl.control.condensed import without_time_limit
from flightctl.control.mpc import Applied
from flightctl.control.reference import TargetPreview
from flightctl.estimation.platform import JerkPredictor
from flightctl.estimation.turn import TurnFilterConfig, TurnPredictor
from flightctl.flightconfig import FlightConfig, PlatformModel
from flightctl.identify import fit_attitude_loop, simulate_first_order
from flightctl.landing import judge_touchdown
from flightctl.link.telemetry import decode_state
from flightctl.link.units import thrust_command
from flightctl.loop import MAX_FAILED_TICKS, WARM_UP_LEAD_S, FlightLoop
from flightctl.mission import AIRBORNE_PHASES, Phase
from flightctl.types import Command, CommandKind, PlatformFix, VehicleObservation
from flightctl.vehicle import load_vehicle
from sim.paths import make_path

VEHICLE = load_vehicle()


def test_turn_predictor_on_a_10hz_noisy_ellipse_and_a_glitch():
    rng = np.random.default_rng(0)
    path = make_path("ellipse", speed_mps=1.0)
    tp = TurnPredictor(TurnFilterConfig(pos_sigma_m=0.02, vel_sigma_mps=0.02))
    errs = []
    for i in range(200):
        t = i * 0.1
        s = path.sample(t)
        pos = s.pos + rng.normal(0, 0.02, 3)
        if i == 120:
            assert not tp.update(t, pos + np.array([5.0, 0, 0]), s.vel)  # a 5 m glitch
            continue
        assert tp.update(t, pos, s.vel + rng.normal(0, 0.02, 3)) or i > 0
        if t > 3:
            pp, _, _ = tp.predict(t + 0.05, 0, 0.01)
            errs.append(np.linalg.norm(pp[0, :2] - path.sample(t + 0.05).pos[:2]))
    assert tp.rejected >= 1
    assert math.sqrt(np.mean(np.square(errs))) < 0.03


def test_jerk_predictor_does_not_lag_when_fixes_skip_ticks():
    jp = JerkPredictor(0.01, 0.005, 0.005)
    for i in range(100):                                     # a fix every 20 ms at 1 m/s
        t = i * 0.02
        jp.update(t, np.array([t, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    pos, _, _ = jp.predict(t + 0.05, 0, 0.01)
    assert pos[0, 0] == pytest.approx(t + 0.05, abs=0.01)


def _preview(n: int, z: float = 0.5) -> TargetPreview:
    pos = np.zeros((n + 1, 3))
    pos[:, 2] = z
    return TargetPreview(pos=pos, vel=np.zeros((n + 1, 3)), acc=np.zeros((n + 1, 3)),
                         floor_z=np.zeros(n + 1))


def test_attitude_mpc_is_stable_steers_toward_the_target_and_holds_on_failure():
    # No wall-clock limit: on a loaded machine the unforced solve must not fail.
    cfg = AttitudeMpcConfig()
    mpc = AttitudeMpc(VEHICLE, AttitudeLoopModel(),
                      replace(cfg, solver=without_time_limit(cfg.solver)))
    rho = np.max(np.abs(np.linalg.eigvals(mpc.Aa - mpc.Ba @ mpc.K)))
    assert rho < 1.0
    x = np.zeros(12)
    x[0], x[2] = -0.3, 0.5                                   # 30 cm behind the target in x
    res = mpc.step(x, _preview(mpc.N))
    assert res.applied == Applied.MPC and res.u[1] > 0       # pitch nose-down: +x
    before = mpc.u_prev.copy()
    held = mpc.step(x, _preview(mpc.N), force_failure=True)
    assert held.applied == Applied.HOLD and np.allclose(held.u, before)
    assert mpc.thrust_n(np.zeros(3)) == pytest.approx(VEHICLE.mass_kg * VEHICLE.gravity_mps2)


def test_identification_recovers_a_known_first_order_loop():
    t = np.arange(0, 1.0, 0.01)
    u = np.where(t >= 0.1, 0.17, 0.0)
    y = simulate_first_order(t, u, 0.12, 0.02) + np.random.default_rng(0).normal(0, 5e-4, t.size)
    fit = fit_attitude_loop(t, u, y)
    assert fit.tau_s == pytest.approx(0.12, rel=0.1)
    assert fit.dead_time_s == pytest.approx(0.02, abs=0.008)
    with pytest.raises(ValueError):
        fit_attitude_loop(t, np.zeros_like(t), y)


@pytest.mark.parametrize("change,failed", [
    ({}, None), ({"inside_deck": False}, "on_deck"), ({"surface": "floor"}, "on_deck"),
    ({"rel_speed_mps": (0.31, 0.1)}, "horizontal_speed"),
    ({"rel_speed_mps": (0.1, 0.51)}, "vertical_speed"), ({"tilt_deg": 21.0}, "tilt"),
    ({"stayed": False}, "stayed"), ({"stayed": None}, "stayed"),
])
def test_landing_definition(change, failed):
    td = {"surface": "deck", "inside_deck": True, "rel_speed_mps": (0.1, 0.3), "tilt_deg": 5.0,
          "stayed": True, **change}
    v = judge_touchdown(td)
    assert v["success"] == (failed is None)
    if failed:
        assert not v["checks"][failed]


def test_link_edge_units():
    hover = VEHICLE.mass_kg * VEHICLE.gravity_mps2
    assert thrust_command(VEHICLE, hover) == pytest.approx(0.5689 * 65535, rel=0.01)
    assert thrust_command(VEHICLE, 0.0) == 0 and thrust_command(VEHICLE, float("nan")) == 0
    assert thrust_command(VEHICLE, 10.0) == 60000
    d = {"stateEstimateZ.x": 1000, "stateEstimateZ.y": -500, "stateEstimateZ.z": 250,
         "stateEstimateZ.vx": 100, "stateEstimateZ.vy": 0, "stateEstimateZ.vz": 0,
         "stateEstimateZ.quat": 0 << 30 | 0, "stateEstimateZ.rateRoll": 0,
         "stateEstimateZ.ratePitch": 1000, "stateEstimateZ.rateYaw": 0}
    from flightctl.link.quatcompress import compress
    d["stateEstimateZ.quat"] = compress((0.0, 0.0, 0.0, 1.0))
    s = decode_state(5, 0.0, d)
    assert s.pos == (1.0, -0.5, 0.25) and s.vel[0] == pytest.approx(0.1)
    assert s.rates[1] == pytest.approx(-1.0), "ratePitch is logged with the legacy sign"
    assert s.quat[0] == pytest.approx(1.0, abs=3e-3)


class _RaisingFeed:
    def latest(self) -> PlatformFix | None:
        raise RuntimeError("feed parser broke")


@pytest.fixture(autouse=True)
def _short_timeout_landing(monkeypatch):
    """The runner's backstop after the time limit, 15 s in flight, at 1 s here: the loops in
    this module fly still or hovering in-test vehicles that never come down, so each flew out
    the whole backstop (the rule is the same at any length; its own test checks it)."""
    import flightctl.runner

    monkeypatch.setattr(flightctl.runner, "TIMEOUT_LANDING_S", 1.0)


class _StillVehicle:
    """An in-test vehicle interface (flightctl's own protocol, not cflib)."""

    def __init__(self) -> None:
        self.sent: list[Command] = []
        self.seq = 0

    def observe(self) -> VehicleObservation:
        self.seq += 1
        return VehicleObservation(self.seq, 0.0, np.zeros(12), True, vbat_v=4.0)

    def send(self, cmd: Command) -> None:
        self.sent.append(cmd)

    @property
    def link_ok(self) -> bool:
        return True


class _StepClock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def wait_until(self, t: float) -> None:
        self.t = max(self.t, t)


def test_a_raising_stage_on_the_ground_never_ends_the_loop_and_never_starts_the_motors():
    events = []
    io = _StillVehicle()
    loop = FlightLoop(VEHICLE, io, _RaisingFeed(), FlightConfig(max_duration_s=1.0),
                      event=lambda t, kind, data: events.append(kind))
    loop.run(_StepClock())
    assert loop.stage_failures >= 99 and events.count("stage_exception") == loop.stage_failures
    assert loop.mission.phase == Phase.PREFLIGHT
    assert {c.kind for c in io.sent} == {CommandKind.STOP}   # a hover setpoint would lift off


class _FeedThatBreaksInTheAir:
    """A still deck 1 m away until the loop is airborne, then the parser raises."""

    def __init__(self, clock: _StepClock) -> None:
        self.clock, self.loop, self.seq = clock, None, 0

    def latest(self) -> PlatformFix | None:
        if self.loop is not None and self.loop.mission.phase in AIRBORNE_PHASES:
            raise RuntimeError("feed parser broke")
        self.seq += 1
        return PlatformFix(self.seq, self.clock.now(), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def test_a_raising_stage_in_the_air_degrades_to_a_level_hold_then_stops():
    clock = _StepClock()
    io, feed = _StillVehicle(), _FeedThatBreaksInTheAir(clock)
    loop = FlightLoop(VEHICLE, io, feed, FlightConfig(max_duration_s=1.5))
    feed.loop = loop
    loop.run(clock)
    took_off = next(i for i, c in enumerate(io.sent) if c.kind == CommandKind.ATTITUDE)
    assert loop.stage_failures >= MAX_FAILED_TICKS
    held = io.sent[took_off + 1:took_off + MAX_FAILED_TICKS]
    assert held and all(c.kind == CommandKind.ATTITUDE and c.roll_rad == c.pitch_rad == 0.0
                        and c.thrust_n > 0 for c in held)            # level hold
    assert io.sent[-1].kind == CommandKind.STOP                       # then stop


class _LateClock(_StepClock):
    """Every wait ends 20 ms after the time asked for: after the first, every tick is late."""

    def wait_until(self, t: float) -> None:
        self.t = max(self.t, t) + 0.02


def _count_warm_ups(clock: _StepClock) -> tuple[FlightLoop, list[float]]:
    loop = FlightLoop(VEHICLE, _StillVehicle(), _StillFeed(clock, 0.0),
                      FlightConfig(max_duration_s=0.5, platform_model=PlatformModel.JERK))
    calls: list[float] = []
    loop.warm_up = lambda: calls.append(clock.t)  # type: ignore[method-assign]
    loop.run(clock)
    return loop, calls


def test_the_warm_up_runs_before_ticks_on_time_and_never_delays_a_late_one():
    """With a fix every tick (the jerk predictor: the only model it runs for)."""
    on_time, calls = _count_warm_ups(_StepClock())
    assert on_time.stats.ticks > 40 and len(calls) >= on_time.stats.ticks - 1
    late, late_calls = _count_warm_ups(_LateClock())
    assert late.stats.ticks > 10 and len(late_calls) <= 1, late_calls


@pytest.mark.parametrize("model, phase_s", [(PlatformModel.JERK, 0.01 - WARM_UP_LEAD_S),
                                             (PlatformModel.ROUTE, 0.0)])
def test_the_platform_fix_is_fused_ahead_of_each_real_time_tick_and_a_failure_falls_back(
        model, phase_s):
    """In real time the newest fix is fused ahead of the tick (FlightLoop.fuse_ahead): the
    jerk filter's in the warm-up window 1.5 ms before it, the 10 Hz path's costlier turn UKF
    and route right after the tick before; the tick itself fuses none. A fusion that raised
    (logged as warm_up_failed, once) leaves the ticks to fuse their own, as in lock-step."""
    clock = _StepClock()
    events: list[str] = []
    loop = FlightLoop(VEHICLE, _StillVehicle(), _StillFeed(clock, 0.0),
                      FlightConfig(max_duration_s=0.5, platform_model=model),
                      event=lambda t, kind, data: events.append(kind))
    assert loop.fuse_after_tick == (model == PlatformModel.ROUTE)
    fused_at: list[tuple[float, bool]] = []   # (clock time, inside a tick)
    in_tick = [False]
    real_tick, real_update = loop.tick, loop.platform.update

    def tick(now, lateness_s=0.0):
        in_tick[0] = True
        try:
            return real_tick(now, lateness_s)
        finally:
            in_tick[0] = False

    def update(*args):
        fused_at.append((clock.t, in_tick[0]))
        if len(fused_at) == 20:
            raise RuntimeError("filter blew up")
        return real_update(*args)

    loop.tick, loop.platform.update = tick, update  # type: ignore[method-assign]
    loop.run(clock)
    ahead = [t for t, inside in fused_at[:19] if not inside]
    assert fused_at[0][1] and len(ahead) == 18       # tick 1 fuses its own, then ahead
    assert all(min(abs(t % 0.01 - phase_s), 0.01 - abs(t % 0.01 - phase_s)) < 1e-9
               for t in ahead)
    assert events.count("warm_up_failed") == 1 and loop.warm_up_lead_s == 0.0
    after = fused_at[20:]
    assert len(after) > 20 and all(inside for _, inside in after)   # the ticks fuse again
    assert len(loop.stats.pre_tick_ms) == 18 and loop.stage_failures == 0


class _StillFeed:
    """A deck standing still 1 m ahead, one fresh fix per call from ``from_s`` on (until then
    nothing: PREFLIGHT waits for the feed)."""

    def __init__(self, clock: _StepClock, from_s: float) -> None:
        self.clock, self.seq, self.from_s = clock, 0, from_s

    def latest(self) -> PlatformFix | None:
        if self.clock.t < self.from_s:
            return None
        self.seq += 1
        return PlatformFix(self.seq, self.clock.t, (1.0, 0.0, 0.1), (0.0, 0.0, 0.0))


class _RestingVehicle(_StillVehicle):
    """Fresh samples with bit-identical values: a drone on the floor, or a stuck estimator."""

    def __init__(self, clock: _StepClock) -> None:
        super().__init__()
        self.clock = clock

    def observe(self) -> VehicleObservation:
        self.seq += 1
        return VehicleObservation(self.seq, self.clock.t, np.zeros(12), True, vbat_v=4.0)


def test_still_telemetry_before_takeoff_is_not_frozen_but_a_stuck_estimate_after_it_is():
    """A drone resting on the floor sends bit-identical telemetry through PREFLIGHT (the SITL's
    estimate has no noise); the frozen clock starts at takeoff, so the flight is not landed
    in place on its first tick, and an estimate that stays stuck is still caught: HOLD past
    70 ms, LAND_IN_PLACE past 300 ms, counted from takeoff."""
    clock = _StepClock()
    loop = FlightLoop(VEHICLE, _RestingVehicle(clock), _StillFeed(clock, from_s=1.5),
                      FlightConfig(max_duration_s=4.0))
    loop.run(clock)
    takeoff = dict(loop.phases)["TAKEOFF"]
    assert takeoff >= 1.0, "PREFLIGHT lasted long enough for still telemetry to count"
    first = {ev.reason: ev.t_s - takeoff for ev in loop.safety_events}
    assert 0.07 < first["telemetry_frozen_70ms"] <= 0.09
    assert 0.3 < first["telemetry_frozen_300ms"] <= 0.32
    assert "LAND_IN_PLACE" in dict(loop.phases)


class _SlowMovingVehicle(_StillVehicle):
    """A sample per tick, stamped now, moving at 1 m/s east; reading it takes 5 ms of wall
    time (a slow machine's tick)."""

    def __init__(self, clock: _StepClock) -> None:
        super().__init__()
        self.clock = clock

    def observe(self) -> VehicleObservation:
        time.sleep(0.005)
        self.seq += 1
        state = np.zeros(12)
        state[3] = 1.0
        return VehicleObservation(self.seq, self.clock.t, state, True, vbat_v=4.0)


def test_in_real_time_the_state_is_predicted_past_the_ticks_own_compute_time_not_in_lockstep():
    """The setpoint leaves a tick's compute time after its clock reading: in real time the
    estimate is predicted that much further (median of recent ticks); a lock-step tick takes
    no simulated time and adds nothing."""
    cfg = FlightConfig(max_duration_s=0.3)
    dead = cfg.attitude_loop.dead_time_s
    clock = _StepClock()
    realtime = FlightLoop(VEHICLE, _SlowMovingVehicle(clock), _StillFeed(clock, 99.0), cfg)
    realtime.run(clock)
    assert realtime.vehicle_stage.x_est is not None
    # metres ahead at 1 m/s beyond the dead time
    lead = realtime.vehicle_stage.x_est[0] - dead * 1.0
    assert 0.005 <= lead <= 0.005 + 0.05, lead
    clock = _StepClock()
    lockstep = FlightLoop(VEHICLE, _SlowMovingVehicle(clock), _StillFeed(clock, 99.0), cfg)
    for k in range(30):
        clock.t = k * cfg.mpc.ts_s
        lockstep.tick(clock.t)
    assert lockstep.vehicle_stage.x_est is not None
    assert lockstep.vehicle_stage.x_est[0] == pytest.approx(dead * 1.0, abs=1e-6)


def test_the_deck_acceleration_fed_forward_is_capped_in_size_not_direction():
    """The preview's |a| is cut to max_target_acc_mps2 (direction kept: a fix glitch or a
    jolt must not become a violent feedforward); a gentle stretch passes untouched. On the
    paper's ellipse (jerk predictor, clean 100 Hz fixes) the long sides need ~1 m/s^2, the
    ends up to 8."""
    clock = _StepClock()
    cfg = FlightConfig(platform_model=PlatformModel.JERK, platform_sigma_m=0.0,
                       platform_sigma_mps=0.0)
    loop = FlightLoop(VEHICLE, _StillVehicle(), _StillFeed(clock, 0.0), cfg)
    path = make_path("ellipse", speed_mps=1.0)
    seen = {"untouched": 0, "capped": 0}
    for k in range(800):
        t = k * 0.01
        s = path.sample(t)
        loop.platform.update(t, s.pos, s.vel)
        _, _, raw = loop.platform.predict(t, loop.N, loop.ts)
        _, _, pa = loop.deck.preview(t)
        norm = np.linalg.norm(raw, axis=1)
        if norm.max() <= cfg.max_target_acc_mps2:
            assert np.array_equal(pa, raw)
            seen["untouched"] += 1
        else:
            capped = np.minimum(norm, cfg.max_target_acc_mps2)
            assert np.linalg.norm(pa, axis=1) == pytest.approx(capped, rel=1e-12)
            # Same directions: each row is the raw one scaled down.
            assert pa == pytest.approx(raw * (capped / np.maximum(norm, 1e-12))[:, None],
                                       rel=1e-12, abs=1e-12)
            seen["capped"] += 1
    assert min(seen.values()) > 50, seen


def test_preflight_plans_the_takeoff_so_the_first_airborne_solve_starts_warm():
    """PREFLIGHT solves the takeoff it would fly and applies nothing; the first TAKEOFF tick
    starts from that solution (a cold start from zero took 95 ADMM iterations)."""
    clock = _StepClock()
    records: list = []
    io = _RestingVehicle(clock)
    loop = FlightLoop(VEHICLE, io, _StillFeed(clock, from_s=0.0),
                      FlightConfig(max_duration_s=0.3), record=records.append)
    loop.run(clock)
    phases = [r.phase for r in records]
    first = phases.index("TAKEOFF")
    assert first >= 1 and set(phases[:first]) == {"PREFLIGHT"}
    assert {c.kind for c in io.sent[:first]} == {CommandKind.STOP}   # planned, not flown
    assert records[first].solver_status == "solved" and records[first].iterations <= 30


def test_the_motors_never_start_under_a_planner_that_cannot_solve_the_takeoff():
    clock = _StepClock()
    cfg = FlightConfig(max_duration_s=2.0)
    cfg = cfg.with_(attitude_mpc=replace(cfg.attitude_mpc,
                                         solver=replace(cfg.attitude_mpc.solver, max_iter=1)),
                    mission=replace(cfg.mission, preflight_timeout_s=1.0))
    events: list = []
    io = _RestingVehicle(clock)
    loop = FlightLoop(VEHICLE, io, _StillFeed(clock, from_s=0.0), cfg,
                      event=lambda t, kind, data: events.append((kind, data)))
    loop.run(clock)
    assert loop.mission.phase == Phase.STOPPED and loop.preflight_gave_up_on == ("takeoff_plan",)
    failed = [data for kind, data in events if kind == "takeoff_plan_failed"]
    assert failed == [{"status": "maximum iterations reached"}]   # once, not every tick
    assert {c.kind for c in io.sent} == {CommandKind.STOP}


class _HoveringVehicle(_StillVehicle):
    """Flying at 0.5 m, a fresh sample per tick (mm of noise: not a frozen estimator); it
    ignores the commands, so it neither reaches the deck nor the floor."""

    def __init__(self, clock: _StepClock) -> None:
        super().__init__()
        self.clock = clock
        self.rng = np.random.default_rng(0)

    def observe(self) -> VehicleObservation:
        self.seq += 1
        state = np.zeros(12)
        state[0:3] = (0.0, 0.0, 0.5) + 1e-3 * self.rng.standard_normal(3)
        return VehicleObservation(self.seq, self.clock.t, state, True, vbat_v=4.0,
                                  flying=True, position_std_m=0.005)


def test_a_flight_past_its_time_limit_lands_in_place_instead_of_cutting_the_motors():
    from flightctl.runner import TIMEOUT_LANDING_S

    clock = _StepClock()
    events: list[tuple[float, str, dict]] = []
    io = _HoveringVehicle(clock)
    loop = FlightLoop(VEHICLE, io, _StillFeed(clock, 0.0), FlightConfig(max_duration_s=2.0),
                      event=lambda t, kind, data: events.append((t, kind, data)))
    loop.run(clock)
    timeouts = [(t, d) for t, kind, d in events if kind == "timeout"]
    assert len(timeouts) == 1 and timeouts[0][1]["action"] == "land_in_place"
    t_limit = timeouts[0][0]
    phases = dict((name, t) for name, t in loop.phases)
    assert "APPROACH" in phases and phases["LAND_IN_PLACE"] >= t_limit   # because of the limit
    # Between the limit and the backstop it kept flying down, never a stop setpoint.
    assert t_limit == pytest.approx(2.0, abs=0.02)
    kinds = {c.kind for c in io.sent[-int(TIMEOUT_LANDING_S / loop.ts) + 5:]}
    assert kinds == {CommandKind.ATTITUDE}
    assert [k for _, k, _ in events].count("timeout_landing_overrun") == 1
    assert clock.t == pytest.approx(2.0 + TIMEOUT_LANDING_S, abs=0.05)
