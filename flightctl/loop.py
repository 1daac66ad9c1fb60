"""The flight loop: the one place that knows the order of the stages (:mod:`flightctl.stages`).

    telemetry -> vehicle estimate (latency-compensated) -> platform estimate and preview
    -> safety monitor -> mission (landing phases) -> MPC -> setpoint -> safety override -> link

Time is injected: ``tick(now)`` does one step at loop time ``now`` and never sleeps, so the same
stages run in real time (:mod:`flightctl.runner`, over the radio) and in lock-step (a driver
that calls ``tick`` and then advances the plant).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from flightctl.control.attitude_mpc import TORQUE_MARGIN
from flightctl.estimation.motor_pipeline import MotorPipeline
from flightctl.estimation.pipeline import SetpointPipeline
from flightctl.estimation.thrust_scale import ThrustScaleEstimator
from flightctl.flightconfig import Actuation, ControlModel, FlightConfig
from flightctl.mission import (
    MissionInputs,
    MissionState,
    Phase,
    Transition,
    deck_frame_offset,
    initial_state,
)
from flightctl.mission import step as mission_step
from flightctl.model.linear import hover_model
from flightctl.runner import MAX_FAILED_TICKS, WARM_UP_LEAD_S, WallClock, run
from flightctl.safety import (
    SafetyAction,
    SafetyEvent,
    SafetyInputs,
    findings,
    preflight_checks,
    to_demand,
)
from flightctl.stages.command import AttitudePlanner, CommandStage, MotorPlanner, Planner
from flightctl.stages.deck import DeckStage
from flightctl.stages.records import (
    NAN3,
    Clock,
    ComputeHooks,
    LandingEstimate,
    LoopStats,
    PlatformFeed,
    TickRecord,
    VehicleIO,
    tick_record,
)
from flightctl.stages.safety import SafetyStage
from flightctl.stages.vehicle import VehicleStage
from flightctl.vehicle import Vehicle

__all__ = ["MAX_FAILED_TICKS", "WARM_UP_LEAD_S", "Clock", "ComputeHooks", "FlightLoop",
           "LandingEstimate", "LoopStats", "PlatformFeed", "TickRecord", "VehicleIO",
           "WallClock"]

Deck = tuple[Any, Any, Any]   # (pos, vel, acc) over the horizon, or three None


class FlightLoop:
    """The stages of one flight and the state they share (the mission, the phases seen)."""

    faults: ComputeHooks | None = None
    """Injected compute faults (``flightctl.faults.inject.ComputeFaults`` plugs in here);
    None in every flight."""
    realtime = False
    """Set by the real-time runner: setpoints then leave a tick's compute time after it."""
    realtime_priority: dict[str, Any] | None = None
    """What the real-time run got (flightctl.realtime): applied, priority, reason."""
    warm_up_lead_s = WARM_UP_LEAD_S
    """How long before each real-time tick :meth:`warm_up` starts [s]; 0 turns it off."""
    stage_failures = 0

    def __init__(self, vehicle: Vehicle, io: VehicleIO, feed: PlatformFeed, cfg: FlightConfig,
                 record: Callable[[TickRecord], None] | None = None,
                 event: Callable[[float, str, dict[str, Any]], None] | None = None,
                 params_verified: bool = True) -> None:
        self.vehicle, self.io, self.feed, self.cfg = vehicle, io, feed, cfg
        self.ts = cfg.mpc.ts_s
        self.model = hover_model(vehicle, self.ts)
        attitude = cfg.actuation == Actuation.ATTITUDE \
            and cfg.control_model == ControlModel.ATTITUDE
        self.planner: Planner = AttitudePlanner(vehicle, cfg) if attitude \
            else MotorPlanner(vehicle, self.model, cfg)
        self.mpc = self.planner.mpc
        self.N = self.planner.N
        loop = cfg.attitude_loop
        pipeline = SetpointPipeline(loop.tau_s, loop.fit_dead_time_s, vehicle.mass_kg,
                                    vehicle.gravity_mps2, loop.gain) if attitude else None
        self.thrust_scale = (ThrustScaleEstimator(vehicle.mass_kg, vehicle.gravity_mps2,
                                                  vehicle.max_collective_n)
                             if cfg.actuation == Actuation.ATTITUDE and cfg.estimate_thrust_scale
                             else None)
        self.record = record or (lambda r: None)
        self.event = event or (lambda t, kind, data: None)

        def emit(t: float, kind: str, data: dict[str, Any]) -> None:
            self.event(t, kind, data)   # through the attribute: a fault harness replaces it
        self.stats = LoopStats()
        motor_pipeline = MotorPipeline(vehicle) if not attitude \
            and cfg.motor_latency_compensation else None
        self.vehicle_stage = VehicleStage(vehicle, cfg, self.ts, pipeline, self.thrust_scale,
                                          motor_pipeline)
        self.deck = DeckStage(feed, cfg, self.N, self.ts, self.stats, emit)
        self.safety = SafetyStage(cfg.safety, params_verified, emit)
        self.command = CommandStage(vehicle, cfg, self.planner, self.model.trim_u, pipeline,
                                    self.thrust_scale, self.ts, motor_pipeline)
        self.platform = self.deck.predictor
        self.fuse_after_tick = self.deck.fuse_after_tick
        self.mission: MissionState = initial_state(0.0)
        self.phases: list[tuple[str, float]] = [(self.mission.phase.name, 0.0)]
        self.aborts = 0
        self._weak_said = False   # the descent_needs_calm_deck event is logged once
        self.landing: LandingEstimate | None = None
        self.preflight_gave_up_on: tuple[str, ...] = ()
        """The checks still failing when PREFLIGHT timed out (empty unless it did)."""
        self.done = False
        self._phase_t = 0.0
        self._warm_inputs: tuple[float, SafetyInputs, MissionState, MissionInputs] | None = None

    @property
    def safety_events(self) -> list[SafetyEvent]:
        return self.safety.events

    @property
    def preflight_failed(self) -> tuple[str, ...]:
        """The preflight checks failing at the last tick (empty once they pass)."""
        return self.safety.preflight_failed

    # ---- one tick ---------------------------------------------------------------------
    def tick(self, now: float, lateness_s: float = 0.0) -> TickRecord:
        """One pass through the stages at loop time ``now``."""
        t_cpu, t_thread = time.perf_counter(), time.thread_time()
        phase = self.mission.phase
        x, tel_age, frozen = self.vehicle_stage.update(self.io.observe(), now, phase,
                                                       self.command.u_applied)
        plat_age = self.deck.estimate(now)
        obs, fix = self.vehicle_stage.obs, self.deck.fix
        t_state = now + self.vehicle_stage.ahead   # the setpoint acts then: so is the deck
        deck: Deck = self.deck.tick_preview(t_state) if fix is not None else (None, None, None)
        pos = tuple(x[0:3].tolist()) if x is not None else NAN3
        action, sin, airborne, std = self.safety.update(
            now, phase, obs, tel_age, frozen, plat_age if fix is not None else math.inf, pos,
            self.vehicle_stage.position_std, self.planner.failures_in_row, self.io.link_ok,
            self.command.takeoff_plan_ok)
        mi = self._mission_inputs(now, x, std, action, airborne, plat_age, deck, t_state)
        self._warm_inputs = (t_state, sin, self.mission, mi)
        self.mission, guidance, transition = mission_step(self.mission, mi, self.cfg.mission)
        if transition is not None:
            self._on_transition(now, transition, x, deck)
        if self.faults is not None:  # fault injection only (flightctl faults); None in flight
            self.faults.before_control(now, self.mission.phase.name)
        result, cmd = self.command.control(guidance, x, deck, now, self.mission.phase,
                                           self._phase_t, lambda: self._solver_fails(now))
        if self.mission.phase is Phase.PREFLIGHT:
            self.command.plan_takeoff(now, x, self.mission, mi, deck, self.event)
        cmd = self.command.override(cmd, action)
        sent = now + (time.perf_counter() - t_cpu) if self.realtime else now
        self.command.send(self.io, cmd, sent, self.vehicle_stage.uplink_s)
        if self.mission.phase in (Phase.LANDED, Phase.STOPPED):
            self.done = True
        compute = time.perf_counter() - t_cpu
        if self.stats.add_tick(compute, time.thread_time() - t_thread, lateness_s, self.ts):
            self.event(now, "overrun_streak", {"ticks": self.stats.overrun_streak,
                                               "compute_ms": round(compute * 1e3, 2)})
        rec = tick_record(now, (phase if transition is None else self.mission.phase).name, x,
                          obs, tel_age, fix, deck[0], deck[1], plat_age, guidance, result, cmd,
                          action.name, compute, lateness_s)
        self.record(rec)
        return rec

    def _mission_inputs(self, now: float, x: np.ndarray | None, std: float,
                        action: SafetyAction, airborne: bool, plat_age: float, deck: Deck,
                        t_state: float) -> MissionInputs:
        pp, pv, _ = deck
        pos = tuple(x[0:3].tolist()) if x is not None else NAN3
        vel = tuple(x[3:6].tolist()) if x is not None else NAN3
        platform_ok = self.deck.fix is not None and plat_age < self.cfg.safety.platform_land_s
        climb, follow = self._thrust_margins()
        weak = climb is not None and climb < self.cfg.mission.turn_descent_min_climb_mps2
        if weak and not self._weak_said:    # climb and follow are known together
            self._weak_said = True
            self.event(now, "descent_needs_calm_deck", {
                "climb_mps2": round(climb or 0.0, 3), "follow_acc_mps2": round(follow or 0.0, 3)})
        deck_acc = self.deck.deck_acc(t_state, pos[2] - float(pp[0][2]), self.mission.phase,
                                      descent_check=weak) \
            if platform_ok and pp is not None else None
        return MissionInputs(
            t_s=now, vehicle_pos_m=pos, vehicle_vel_mps=vel, position_std_m=std,
            platform_pos_m=tuple(pp[0].tolist()) if platform_ok else None,
            platform_vel_mps=tuple(pv[0].tolist()) if platform_ok else None,
            floor_z_m=self.cfg.floor_z_m, preflight_ok=not self.preflight_failed,
            demand=to_demand(action), airborne=airborne, deck_acc_mps2=deck_acc,
            climb_mps2=climb, follow_acc_mps2=follow,
            platform_landing_ok=self.deck.fix is None or self.deck.fix.landing_ok)

    def _thrust_margins(self) -> tuple[float | None, float | None]:
        """(climb, follow) of :class:`~flightctl.mission.state.MissionInputs` from the learnt
        thrust scale s: with r = s T_max / (m g) the thrust-to-weight, climb = g (margin r - 1)
        (margin: the attitude MPC's TORQUE_MARGIN) and follow = g sqrt(r^2 - 1) [m/s^2];
        (None, None) without the estimate (motor commands)."""
        if self.thrust_scale is None:
            return None, None
        v = self.vehicle
        ratio = self.thrust_scale.scale * v.max_collective_n / v.weight_n
        return (v.gravity_mps2 * (TORQUE_MARGIN * ratio - 1.0),
                v.gravity_mps2 * math.sqrt(max(0.0, ratio * ratio - 1.0)))

    def _solver_fails(self, now: float) -> bool:
        return self.faults is not None and self.faults.solver_fails(now)

    def _on_transition(self, now: float, transition: Transition, x: np.ndarray | None,
                       deck: Deck) -> None:
        source, target, condition = transition.source, transition.target, transition.condition
        self.phases.append((target.name, now))
        self._phase_t = now
        if target == Phase.ABORT:
            self.aborts += 1
        detail: dict[str, Any] = {"from": source.name, "to": target.name,
                                  "condition": condition}
        if condition == "preflight_timeout":
            self.preflight_gave_up_on = self.preflight_failed
            detail["failed_checks"] = list(self.preflight_failed)
        self.event(now, "phase", detail)
        pp, pv, _ = deck
        if target == Phase.TOUCHDOWN and x is not None and pp is not None and pv is not None:
            heading = math.atan2(pv[0][1], pv[0][0]) if math.hypot(pv[0][0], pv[0][1]) > 1e-3 \
                else 0.0
            off = deck_frame_offset((x[0], x[1]), (pp[0][0], pp[0][1]), heading)
            rel = x[3:6] - pv[0]
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(x[6]) * math.cos(x[7])))))
            self.landing = LandingEstimate(now, (float(off[0]), float(off[1])),
                                           (float(math.hypot(rel[0], rel[1])), float(-rel[2])),
                                           tilt)

    def request_operator_land(self) -> None:
        """The first Ctrl-C: the safety monitor lands in place (or stops, on the ground)."""
        self.safety.operator_land = True

    def request_operator_stop(self) -> None:
        """Ctrl-C or the e-stop key: the safety monitor turns it into an emergency stop."""
        self.safety.operator_stop = True

    # ---- real time --------------------------------------------------------------------
    def run(self, clock: Clock, should_stop: Callable[[], bool] = lambda: False,
            should_land: Callable[[], bool] = lambda: False) -> None:
        """Tick at 1 / Ts on ``clock`` until LANDED/STOPPED (:func:`flightctl.runner.run`)."""
        run(self, clock, should_stop, should_land)

    def fuse_ahead(self, t_next: float) -> None:
        """Fuse the newest platform fix and predict the deck for the tick at ``t_next``
        before it (:meth:`flightctl.stages.deck.DeckStage.fuse_ahead`): none of it depends on
        the telemetry, so the platform filter's update (1-2 ms on the 10 Hz path), the
        preview, the flat attitude and the calm-deck peaks leave the path from telemetry to
        setpoint. Real time only; a lock-step tick fuses and predicts its own."""
        self.deck.fuse_ahead(t_next, self.vehicle_stage.ahead, self.mission.phase,
                             self.planner.prepare_reference)

    def warm_up(self) -> None:
        """Run the last tick's side-effect-free stages again on that tick's own inputs and
        discard the results: the platform preview (unless :meth:`fuse_ahead` made it), the
        setpoint replay, the safety and preflight rules, the mission table, the MPC reference,
        a scratch copy of the platform filter and the last QP on a scratch solver
        (:meth:`prepare_warm_up`). Nothing a later tick reads changes (tested: a lock-step
        landing is identical with a warm-up before every tick).

        Why: on some machines a thread that sleeps loses its caches and branch predictors (on
        a shared 2-core host a small workload took 13x longer right after an 8 ms sleep than
        back to back; ``flightctl bench --sitl`` measures it), so every real-time tick ran its
        code cold: its compute cost about 1.3x the same tick in lock-step, where ticks run
        back to back. Run just before the tick, with no sleep in between, this puts the
        tick's code paths back in the caches."""
        if self._warm_inputs is None:
            return
        t_state, sin, mission, mi = self._warm_inputs
        if self.deck.fix is not None and self.deck.prepared is None:
            self.deck.preview(t_state)
        obs, pipeline = self.vehicle_stage.obs, self.vehicle_stage.pipeline
        if pipeline is not None and obs is not None and obs.finite:
            pipeline.predict(obs.state, obs.sample_t_s, t_state, obs.uplink_delay_s,
                             self.cfg.floor_z_m)
        findings(sin, self.cfg.safety)
        preflight_checks(sin, self.cfg.safety)
        mission_step(mission, mi, self.cfg.mission)
        warm_filter = getattr(self.platform, "warm_up", None)
        if warm_filter is not None:
            warm_filter()
        self.planner.warm_up(self.command.warm_target)

    def prepare_warm_up(self) -> None:
        """Build what :meth:`warm_up` needs before the first tick (the MPC's scratch QP)."""
        self.planner.prepare_warm_up()
