"""The flight loop: the one place that knows the order of the stages.

    telemetry -> vehicle estimate (latency-compensated) -> platform estimate and preview
    -> safety monitor -> mission (landing phases) -> MPC -> setpoint -> safety override -> link

Time is injected: ``tick(now)`` does one step at loop time ``now`` and never sleeps, so the same
code runs in real time (``run`` with a wall clock, over the radio) and in lock-step (a driver
that calls ``tick`` and then advances the plant).
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from flightctl.control.attitude_mpc import AttitudeMpc
from flightctl.control.mpc import Applied, MpcController, MpcResult
from flightctl.control.reference import TargetPreview
from flightctl.estimation.pipeline import SetpointPipeline
from flightctl.estimation.platform import (
    JerkPredictor,
    horizontal_acc_norms,
    peak_horizontal_acc,
)
from flightctl.estimation.route import RoutePredictor
from flightctl.estimation.shift import MAX_SHIFT_S, shift_preview
from flightctl.estimation.thrust_scale import ThrustScaleEstimator
from flightctl.estimation.turn import TurnFilterConfig, TurnPredictor
from flightctl.estimation.vehicle_kf import VehicleKalmanFilter
from flightctl.flightconfig import Actuation, ControlModel, FlightConfig, PlatformModel
from flightctl.mission import (
    AIRBORNE_PHASES,
    Guidance,
    GuidanceMode,
    MissionInputs,
    MissionState,
    Phase,
    deck_frame_offset,
    initial_state,
    takeoff_guidance,
)
from flightctl.mission import step as mission_step
from flightctl.model.dynamics import thrust_axis
from flightctl.model.linear import hover_model
from flightctl.safety import (
    SafetyAction,
    SafetyEvent,
    SafetyInputs,
    SafetyMonitor,
    findings,
    override_attitude_setpoint,
    preflight_checks,
    to_demand,
)
from flightctl.types import STOP_COMMAND, Command, CommandKind, PlatformFix, VehicleObservation
from flightctl.vehicle import Vehicle


class VehicleIO(Protocol):
    def observe(self) -> VehicleObservation | None: ...
    def send(self, cmd: Command) -> None: ...
    @property
    def link_ok(self) -> bool: ...


WARM_UP_LEAD_S = 0.0015
"""A real-time tick's warm-up starts this long before the tick (:meth:`FlightLoop.warm_up`)."""


class PlatformFeed(Protocol):
    """The newest platform fix. A feed may also offer ``drain_events() -> [(t, kind, data)]``
    (the beacon bridge's alarms), which the loop writes to the event log."""

    def latest(self) -> PlatformFix | None: ...


class Clock(Protocol):
    def now(self) -> float: ...
    def wait_until(self, t: float) -> None: ...


class WallClock:
    """Monotonic seconds since construction; ``wait_until`` sleeps."""

    def __init__(self) -> None:
        self.t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self.t0

    def wait_until(self, t: float) -> None:
        delay = t - self.now()
        if delay > 0:
            time.sleep(delay)


@dataclass
class TickRecord:
    """What one tick saw and did (SI; world ENU). Written to the flight log."""

    t: float
    phase: str
    x_est: np.ndarray
    meas: np.ndarray
    telemetry_age_s: float
    vbat_v: float
    fix_pos: np.ndarray      # newest accepted platform fix (raw), world ENU [m]
    fix_vel: np.ndarray      # its velocity [m/s]
    fix_t: float             # its measurement time on the loop clock [s]
    platform_pos: np.ndarray
    platform_vel: np.ndarray
    platform_age_s: float
    target_pos: np.ndarray
    target_vel: np.ndarray
    applied: str
    solver_status: str
    iterations: int
    solve_ms: float
    u: np.ndarray
    du: np.ndarray
    command: Command
    safety_action: str
    compute_ms: float
    lateness_ms: float


@dataclass
class LandingEstimate:
    """The loop's own view of the touchdown (the SITL's ground truth may replace it)."""

    t_s: float
    offset_m: tuple[float, float]
    rel_speed_mps: tuple[float, float]
    tilt_deg: float


@dataclass
class LoopStats:
    ticks: int = 0
    overruns: int = 0
    compute_ms: list[float] = field(default_factory=list)
    compute_cpu_ms: list[float] = field(default_factory=list)
    lateness_ms: list[float] = field(default_factory=list)
    # Real time: the platform fusion done ahead of each tick (FlightLoop.fuse_ahead), not in
    # compute_ms; the two together are the work of a period.
    pre_tick_ms: list[float] = field(default_factory=list)
    # Real time: how the ticks got their platform preview when it was prepared ahead (used as
    # made, shifted to the tick's time, or predicted again: the time moved too far).
    preview_reused: int = 0
    preview_shifted: int = 0
    preview_redone: int = 0


THRUST_LEARNING_PHASES = frozenset({Phase.TAKEOFF, Phase.APPROACH, Phase.ABORT})
"""Where the thrust scale is learnt: in the air at the hover height, never near a surface."""
THRUST_LEARNING_MIN_HEIGHT_M = 0.15
"""...and at least this high above the floor (the floor holds a_z at 0 under the feet)."""
ON_FLOOR_HEIGHT_M, ON_FLOOR_CLIMB_MPS = 0.02, 0.05
"""Taking off but below this height and climbing slower: still resting on the floor."""


class ComputeHooks(Protocol):
    """What a fault injector plugs into the loop from outside: called once a tick after the
    mission step and before the controller, and asked whether this tick's solve must fail."""

    def before_control(self, now: float, phase: str) -> None: ...

    def solver_fails(self, now: float) -> bool: ...


class FlightLoop:
    def __init__(self, vehicle: Vehicle, io: VehicleIO, feed: PlatformFeed, cfg: FlightConfig,
                 record: Callable[[TickRecord], None] | None = None,
                 event: Callable[[float, str, dict[str, Any]], None] | None = None,
                 params_verified: bool = True) -> None:
        self.vehicle, self.io, self.feed, self.cfg = vehicle, io, feed, cfg
        self.params_verified = params_verified
        self.ts = cfg.mpc.ts_s
        self.model = hover_model(vehicle, self.ts)
        self.attitude_model = (cfg.actuation == Actuation.ATTITUDE
                               and cfg.control_model == ControlModel.ATTITUDE)
        self.mpc: MpcController | AttitudeMpc
        if self.attitude_model:
            self.mpc = AttitudeMpc(vehicle, cfg.attitude_loop, cfg.attitude_mpc)
            self.mpc.predict_states = False   # the command is its own first input
        else:
            self.mpc = MpcController(vehicle, self.model, cfg.mpc)
        self.N = self.mpc.N
        self._tk = np.arange(self.N + 1) * self.ts   # the preview's times from now
        self._tk.flags.writeable = False
        self.pipeline = (SetpointPipeline(cfg.attitude_loop.tau_s,
                                          cfg.attitude_loop.fit_dead_time_s, vehicle.mass_kg,
                                          vehicle.gravity_mps2, cfg.attitude_loop.gain)
                         if self.attitude_model else None)
        self.thrust_scale = (ThrustScaleEstimator(vehicle.mass_kg, vehicle.gravity_mps2,
                                                  vehicle.max_collective_n)
                             if cfg.actuation == Actuation.ATTITUDE and cfg.estimate_thrust_scale
                             else None)
        self.kf = (VehicleKalmanFilter(vehicle, self.ts, cfg.telemetry_sigma_m,
                                       cfg.telemetry_sigma_mps)
                   if cfg.telemetry_sigma_m > 0 else None)
        self.platform: TurnPredictor | RoutePredictor | JerkPredictor
        if cfg.platform_model in (PlatformModel.TURN, PlatformModel.ROUTE):
            turn = TurnPredictor(TurnFilterConfig(
                pos_sigma_m=max(cfg.platform_sigma_m, 1e-3),
                vel_sigma_mps=max(cfg.platform_sigma_mps, 1e-3)))
            self.platform = turn if cfg.platform_model == PlatformModel.TURN \
                else RoutePredictor(turn)
        else:
            self.platform = JerkPredictor(self.ts, cfg.platform_sigma_m, cfg.platform_sigma_mps)
        self.fuse_after_tick = not isinstance(self.platform, JerkPredictor)
        # The jerk predictor's previews start on whole steps behind its fix (preview_start).
        self._on_grid = isinstance(self.platform, JerkPredictor)
        self.monitor = SafetyMonitor(cfg.safety)
        self.mission: MissionState = initial_state(0.0)
        self.record = record or (lambda r: None)
        self.event = event or (lambda t, kind, data: None)
        self.stats = LoopStats()
        self.phases: list[tuple[str, float]] = [(self.mission.phase.name, 0.0)]
        self.safety_events: list[SafetyEvent] = []
        self.aborts = 0
        self.landing: LandingEstimate | None = None
        self.preflight_failed: tuple[str, ...] = ()
        """The preflight checks failing at the last tick (empty once they pass)."""
        self.preflight_gave_up_on: tuple[str, ...] = ()
        """The checks still failing when PREFLIGHT timed out (empty unless it did)."""
        self._obs: VehicleObservation | None = None
        self._obs_seq = -1
        self._frozen_since: float | None = None
        self._last_values: tuple[float, ...] | None = None
        self._values_since = 0.0
        self._airborne_since: float | None = None
        self._x_est: np.ndarray | None = None
        self._ahead = 0.0
        self._fix: PlatformFix | None = None
        self._fix_seq = -1
        self._u_applied = self.model.trim_u.copy()
        self._last_cmd = STOP_COMMAND
        self._phase_t = 0.0
        self.done = False
        self._hover_n = vehicle.mass_kg * vehicle.gravity_mps2

    # ---- estimation -------------------------------------------------------------------
    def _vehicle_estimate(self, now: float) -> tuple[np.ndarray | None, float, float]:
        """(latency-compensated estimate, telemetry age [s], frozen duration [s])."""
        obs = self.io.observe()
        if obs is not None and obs.seq != self._obs_seq:
            self._obs, self._obs_seq = obs, obs.seq
            values = tuple(obs.state.tolist())
            if values != self._last_values:
                self._last_values, self._frozen_since = values, None
                self._values_since = obs.sample_t_s
            elif self._frozen_since is None:
                # Frozen since the first sample that carried these values, not since the
                # repeat arrived (a late repeat must not hide how long they have been frozen).
                self._frozen_since = min(now, self._values_since)
            if self.thrust_scale is not None:
                s = obs.state
                height = float(s[2]) - self.cfg.floor_z_m
                clear = self.mission.phase in THRUST_LEARNING_PHASES and \
                    height > THRUST_LEARNING_MIN_HEIGHT_M
                stuck = self.mission.phase is Phase.TAKEOFF and height < ON_FLOOR_HEIGHT_M \
                    and float(s[5]) < ON_FLOOR_CLIMB_MPS
                self.thrust_scale.observe(obs.sample_t_s, float(s[5]), float(s[6]),
                                          float(s[7]), clear, stuck)
            if obs.finite:
                meas = obs.state
                x = self.kf.update(meas, self._u_applied) if self.kf is not None else meas.copy()
                ahead = obs.uplink_delay_s + self.cfg.command_delay_s + self._compute_lead_s
                if self.attitude_model:
                    ahead += self.cfg.attitude_loop.dead_time_s
                self._ahead, self._uplink_s = ahead, obs.uplink_delay_s
                if self.pipeline is not None:
                    self._x_est = self.pipeline.predict(x, obs.sample_t_s, now + ahead,
                                                        obs.uplink_delay_s, self.cfg.floor_z_m)
                else:
                    self._x_est = self._propagate(x, max(0.0, now - obs.sample_t_s) + ahead)
                self._x_est_t = now + ahead
        elif self._x_est is not None:
            if self.pipeline is not None:
                self._x_est = self.pipeline.predict(self._x_est, self._x_est_t,
                                                    now + self._ahead, self._uplink_s,
                                                    self.cfg.floor_z_m)
                self._x_est_t = max(self._x_est_t, now + self._ahead)
            else:
                self._x_est = self._propagate(self._x_est, self.ts)
        age = now - self._obs.sample_t_s if self._obs is not None else math.inf
        frozen = now - self._frozen_since if self._frozen_since is not None else 0.0
        return self._x_est, age, frozen

    def _on_the_wire(self, cmd: Command, now: float, t_cpu: float) -> Command:
        """The command as sent: an attitude command's thrust divided by the estimated thrust
        scale (:mod:`flightctl.estimation.thrust_scale`); the loop plans in effective thrust."""
        if self.thrust_scale is None or cmd.kind != CommandKind.ATTITUDE:
            return cmd
        wire = replace(cmd, thrust_n=self.thrust_scale.correct(cmd.thrust_n))
        sent = now + (time.perf_counter() - t_cpu) if self._realtime else now
        self.thrust_scale.sent(sent + self._uplink_s, wire.thrust_n)
        return wire

    def _propagate(self, x: np.ndarray, dt: float) -> np.ndarray:
        """Predict the 12-state forward by ``dt`` with the last command's thrust:
        p += v dt + a dt^2 / 2, v += a dt with a = R e3 T / m - g e3, angles += rates dt."""
        if dt <= 0:
            return x
        v = self.vehicle
        thrust = float(np.sum(v.thrust_n(self._u_applied)))
        bx, by, bz = thrust_axis(float(x[6]), float(x[7]), float(x[8]))
        k = thrust / v.mass_kg
        acc = np.array([bx * k, by * k, bz * k - v.gravity_mps2])
        out = x.copy()
        out[0:3] += x[3:6] * dt + 0.5 * acc * dt * dt
        out[3:6] += acc * dt
        out[6:9] += x[9:12] * dt
        return out

    def _platform_estimate(self, now: float) -> float:
        """Fuse a new fix (stamped with its measurement time on the loop clock) unless
        :meth:`fuse_ahead` already did for this tick; return the age [s] of the newest
        accepted one."""
        if self._fused_ahead:
            self._fused_ahead = False
        else:
            # The one place that drops what fuse_ahead prepared: it was made before this
            # fusion (or by a fuse_ahead that raised) and is not this tick's.
            self._prepared = self._prepared_deck = None
            self._fuse_newest_fix(now)
        return now - self._fix.t_s if self._fix is not None else math.inf

    def fuse_ahead(self, t_next: float) -> None:
        """Fuse the newest platform fix now, before the tick at ``t_next``, which then does not
        (a fix arriving in between waits for the next tick), predict the deck's preview for
        the time that tick will need (``t_next`` plus the last latency lead; the tick shifts
        it to its own time, :mod:`flightctl.estimation.shift`), on the jerk path the attitude
        MPC's reference attitude for it and, descending, the calm-deck check's peaks
        (:meth:`_deck_acc`).
        None of these depends on the vehicle's telemetry, so this takes the platform filter's
        update (the 10 Hz path's turn UKF and route refit: 1-2 ms), the preview (0.3 ms), the
        flat attitude (0.1 ms) and the peaks (0.2 ms) off the path from telemetry to
        setpoint. Real time only, from the warm-up window or, with ``fuse_after_tick``,
        right after the tick before; a lock-step tick fuses and predicts its own."""
        self._prepared = self._prepared_deck = None
        self._fuse_newest_fix(t_next)
        self._fused_ahead = True
        if self._fix is not None:
            t_state = t_next + self._ahead
            if self._on_grid:
                # Rows from a step earlier to a step later than expected: a tick whose time
                # rounds to the next or the last step takes its rows from the same arrays.
                start = self.platform.preview_start(t_state - self.ts, self.ts)
                pp, pv, pa = self._platform_preview(t_state - self.ts, self.N + 2)
                k = round((self.platform.preview_start(t_state, self.ts) - start) / self.ts)
                if isinstance(self.mpc, AttitudeMpc):
                    self.mpc.prepare_reference(pa[k:k + self.N + 1])
            else:
                # Not the reference: a real-time tick's time is never the expected one to the
                # bit, and a shifted preview's acceleration is another one.
                start = self.platform.preview_start(t_state, self.ts)
                pp, pv, pa = self._platform_preview(t_state)
            self._prepared = (start, pp, pv, pa)
            if self.mission.phase in DECK_ACC_PHASES:
                steps = max(1, round(self.cfg.touchdown_window_s / DECK_ACC_STEP_S))
                norms = horizontal_acc_norms(self.platform, t_state, steps, DECK_ACC_STEP_S)
                self._prepared_deck = (self.platform.preview_start(t_state, DECK_ACC_STEP_S),
                                       np.maximum.accumulate(norms))

    def _tick_preview(self, t_state: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The deck's preview from ``t_state``: the one :meth:`fuse_ahead` prepared (on the
        jerk predictor's grid: its rows from this start), moved to this time if it starts up
        to MAX_SHIFT_S away, else predicted now."""
        prepared, self._prepared = self._prepared, None
        if prepared is not None:
            start, pp, pv, pa = prepared
            dt = self.platform.preview_start(t_state, self.ts) - start
            if self._on_grid:
                k, n = round(dt / self.ts), self.N + 1
                if abs(dt - k * self.ts) < 1e-9 and 0 <= k <= pp.shape[0] - n:
                    self.stats.preview_reused += 1
                    return pp[k:k + n], pv[k:k + n], pa[k:k + n]
            elif dt == 0.0:
                self.stats.preview_reused += 1
                return pp, pv, pa
            elif abs(dt) <= MAX_SHIFT_S:
                self.stats.preview_shifted += 1
                return shift_preview(pp, pv, pa, dt, self.ts)
            self.stats.preview_redone += 1
        return self._platform_preview(t_state)

    def _fuse_newest_fix(self, now: float) -> None:
        drain = getattr(self.feed, "drain_events", None)
        if drain is not None:
            for _, kind, data in drain():
                self.event(now, kind, data)
        fix = self.feed.latest()
        if fix is not None and fix.seq != self._fix_seq:
            self._fix_seq = fix.seq
            if self.platform.update(fix.t_s, np.asarray(fix.pos), np.asarray(fix.vel)):
                self._fix = fix
            else:
                self.event(now, "platform_fix_rejected", {"t_s": fix.t_s, "pos": fix.pos})

    def _deck_acc(self, now: float, height_m: float) -> float | None:
        """Peak predicted horizontal deck acceleration over the touchdown window, only while
        descending (it costs a longer prediction). The window is touchdown_window_s, or less
        once the touchdown is nearer: the time left to sink from ``height_m`` (above the deck)
        to the TOUCHDOWN height at the final descent rate, plus the motors' idle ramp. A drone
        a few mm above the TOUCHDOWN height is down within a tick or two; climbing it back
        because the deck turns 0.45 s later kept a noiseless lock-step ellipse from ever
        landing (it reached the deck a tick after each calm window closed).

        The running peaks over the whole window may come from :meth:`fuse_ahead`: used when
        they start where this window does, or (a continuous-time predictor) up to
        MAX_SHIFT_S away, by which a peak over 50 ms steps moves by at most the deck's jerk
        times the shift (0.1 m/s^2 at the 1 m/s ellipse's ends, ~50 m/s^3, against the 2.5
        m/s^2 calm-deck limit)."""
        prepared, self._prepared_deck = self._prepared_deck, None
        if self.mission.phase not in DECK_ACC_PHASES:
            return None
        mc = self.cfg.mission
        left = max(0.0, height_m - mc.touchdown_height_m) / mc.final_descend_speed_mps \
            + mc.touchdown_idle_s if math.isfinite(height_m) else math.inf
        steps = max(1, round(min(self.cfg.touchdown_window_s, left) / DECK_ACC_STEP_S))
        if prepared is not None and steps < prepared[1].size and abs(
                self.platform.preview_start(now, DECK_ACC_STEP_S) - prepared[0]) <= MAX_SHIFT_S:
            return float(prepared[1][steps])
        return peak_horizontal_acc(self.platform, now, steps, DECK_ACC_STEP_S)

    def _platform_preview(self, now: float, steps: int | None = None
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The deck over the horizon (or ``steps``) from now, predicted by the platform
        model. Each row is capped on its own, so any rows of a longer preview are those of a
        shorter one starting there."""
        pp, pv, pa = self.platform.predict(now, self.N if steps is None else steps, self.ts)
        # A fix glitch or a jolt must not become a violent feedforward: cap |a|.
        cap = self.cfg.max_target_acc_mps2
        norm2 = (pa * pa).sum(axis=1)
        if norm2.max() > cap * cap:
            pa = pa * np.minimum(1.0, cap / np.sqrt(np.maximum(norm2, 1e-18)))[:, None]
        return pp, pv, pa

    # ---- one tick ---------------------------------------------------------------------
    def tick(self, now: float, lateness_s: float = 0.0) -> TickRecord:
        t_cpu = time.perf_counter()
        t_thread = time.thread_time()
        x, tel_age, frozen = self._vehicle_estimate(now)
        plat_age = self._platform_estimate(now)
        obs = self._obs
        have_platform = self._fix is not None
        # The state is predicted to now + ahead (when the setpoint acts): so is the deck.
        t_state = now + self._ahead
        pp, pv, pa = self._tick_preview(t_state) if have_platform else (None, None, None)
        pos = tuple(x[0:3].tolist()) if x is not None else (math.nan,) * 3
        vel = tuple(x[3:6].tolist()) if x is not None else (math.nan,) * 3
        airborne = self.mission.phase in AIRBORNE_PHASES or bool(obs and obs.flying)
        if not airborne:
            self._airborne_since = None
        else:
            if self._airborne_since is None:
                self._airborne_since = now
            # A drone resting on the floor before the flight may send bit-identical telemetry
            # (a simulated estimate has no noise): frozen counts from when the flight began,
            # so a stuck estimator is still caught within frozen_telemetry_s of takeoff.
            frozen = min(frozen, now - self._airborne_since)
        # Telemetry older than the hold limit: the position is a prediction, not known.
        std = self._position_std(obs) if tel_age <= self.cfg.safety.telemetry_hold_s \
            else math.inf
        sin = SafetyInputs(
            t_s=now, telemetry_age_s=tel_age, telemetry_finite=bool(obs and obs.finite),
            telemetry_frozen_s=frozen, platform_age_s=plat_age if have_platform else math.inf,
            battery_v=obs.vbat_v if obs else math.nan, low_power_flag=bool(obs and obs.low_power),
            tumbled=bool(obs and obs.tumbled), crashed=bool(obs and obs.crashed),
            locked=bool(obs and obs.locked), vehicle_pos_m=pos,
            solver_failures_in_row=self.mpc.failures_in_row, operator_stop=self._operator_stop,
            operator_land=self._operator_land,
            airborne=airborne, link_ok=self.io.link_ok, params_verified=self.params_verified,
            position_std_m=std, takeoff_plan_ok=self._takeoff_plan_ok)
        action, events = self.monitor.update(sin)
        for ev in events:
            self.safety_events.append(ev)
            self.event(now, "safety", {"action": ev.action.name, "reason": ev.reason})
        self.preflight_failed = tuple(preflight_checks(sin, self.cfg.safety))
        preflight_ok = not self.preflight_failed
        platform_ok = have_platform and plat_age < self.cfg.safety.platform_land_s
        mi = MissionInputs(
            t_s=now, vehicle_pos_m=pos, vehicle_vel_mps=vel,
            position_std_m=std,
            platform_pos_m=tuple(pp[0].tolist()) if platform_ok else None,  # type: ignore
            platform_vel_mps=tuple(pv[0].tolist()) if platform_ok else None,  # type: ignore
            floor_z_m=self.cfg.floor_z_m, preflight_ok=preflight_ok,
            demand=to_demand(action), airborne=airborne,
            deck_acc_mps2=self._deck_acc(t_state, pos[2] - float(pp[0][2]))
            if platform_ok and pp is not None else None)
        prev_phase = self.mission.phase
        self._warm_inputs = (t_state, sin, self.mission, mi)
        self.mission, guidance, transition = mission_step(self.mission, mi, self.cfg.mission)
        if transition is not None:
            self._on_transition(now, transition.source, transition.target, transition.condition,
                                x, pp, pv)
        if self.faults is not None:  # fault injection only (flightctl faults); None in flight
            self.faults.before_control(now, self.mission.phase.name)
        result, cmd = self._control(guidance, x, pp, pv, pa, now)
        if self.mission.phase is Phase.PREFLIGHT:
            self._plan_takeoff(now, x, mi, pp, pv, pa)
        cmd = self._override(cmd, action)
        if self.pipeline is not None:
            # In real time the setpoint leaves after this tick's compute; in lock-step at once.
            sent = now + (time.perf_counter() - t_cpu) if self._realtime else now
            if cmd.kind == CommandKind.ATTITUDE:
                self.pipeline.record(sent, cmd.roll_rad, cmd.pitch_rad, cmd.thrust_n)
            else:
                self.pipeline.record(sent, None, None, 0.0)
        self.io.send(self._on_the_wire(cmd, now, t_cpu))
        self._last_cmd = cmd
        if self.mission.phase in (Phase.LANDED, Phase.STOPPED):
            self.done = True
        compute = time.perf_counter() - t_cpu
        self.stats.ticks += 1
        self.stats.compute_ms.append(compute * 1e3)
        self.stats.compute_cpu_ms.append((time.thread_time() - t_thread) * 1e3)
        self.stats.lateness_ms.append(lateness_s * 1e3)
        self.stats.overruns += compute > self.ts
        self._overrun_streak = self._overrun_streak + 1 if compute > self.ts else 0
        if self._overrun_streak == OVERRUN_STREAK:
            self.event(now, "overrun_streak", {"ticks": OVERRUN_STREAK,
                                               "compute_ms": round(compute * 1e3, 2)})
        target_pos = guidance.target_m if guidance.target_m is not None else (math.nan,) * 3
        target_vel = guidance.target_vel_mps if guidance.target_vel_mps is not None \
            else (math.nan,) * 3
        fix = self._fix
        rec = TickRecord(
            t=now, phase=prev_phase.name if transition is None else self.mission.phase.name,
            x_est=x.copy() if x is not None else np.full(12, np.nan),
            meas=obs.state.copy() if obs is not None else np.full(12, np.nan),
            telemetry_age_s=tel_age, vbat_v=obs.vbat_v if obs is not None else math.nan,
            fix_pos=np.asarray(fix.pos, float) if fix is not None else np.full(3, np.nan),
            fix_vel=np.asarray(fix.vel, float) if fix is not None else np.full(3, np.nan),
            fix_t=fix.t_s if fix is not None else math.nan,
            platform_pos=pp[0].copy() if pp is not None else np.full(3, np.nan),
            platform_vel=pv[0].copy() if pv is not None else np.full(3, np.nan),
            platform_age_s=plat_age, target_pos=np.asarray(target_pos, float),
            target_vel=np.asarray(target_vel, float),
            applied=result.applied.value if result else "none",
            solver_status=result.solver_status if result else "none",
            iterations=result.iterations if result else 0,
            solve_ms=result.solve_time_s * 1e3 if result else 0.0,
            u=_pad4(result.u) if result else np.zeros(4),
            du=_pad4(result.du) if result else np.zeros(4), command=cmd,
            safety_action=action.name, compute_ms=compute * 1e3, lateness_ms=lateness_s * 1e3)
        self.record(rec)
        return rec

    _operator_stop = False
    _operator_land = False
    _takeoff_plan_ok = False
    """The last PREFLIGHT tick's takeoff plan solved (:meth:`_plan_takeoff`)."""
    _takeoff_plan_status: str | None = None

    def _plan_takeoff(self, now: float, x: np.ndarray | None, mi: MissionInputs,
                      pp: np.ndarray | None, pv: np.ndarray | None, pa: np.ndarray | None
                      ) -> None:
        """PREFLIGHT: solve the takeoff the vehicle would fly if the next tick took off (the
        mission's takeoff guidance from here, the same ``u_prev``), apply nothing, and let the
        next tick's preflight check read whether it solved. The first airborne tick then starts
        from this solution (about 10 ADMM iterations instead of 95 from zero) with its code
        warm, and the motors never start under a planner that cannot solve that tick."""
        if x is None:  # no estimate yet: nothing to plan from (the telemetry check says so)
            self._takeoff_plan_ok = False
            return
        target = self._preview(takeoff_guidance(self.mission, mi, self.cfg.mission), pp, pv, pa)
        self._warm_target = target
        sol = self.mpc.rehearse(x, target)
        if not sol.ok and sol.status != self._takeoff_plan_status:  # once per cause, not per tick
            self.event(now, "takeoff_plan_failed", {"status": sol.status})
        self._takeoff_plan_ok, self._takeoff_plan_status = sol.ok, sol.status

    def _position_std(self, obs: VehicleObservation | None) -> float:
        """1-sigma position uncertainty: the vehicle filter's when it runs, else telemetry's."""
        if obs is None:
            return math.inf
        if self.kf is not None:
            return float(math.sqrt(max(self.kf.position_variance)))
        return obs.position_std_m

    def request_operator_land(self) -> None:
        """The first Ctrl-C: the safety monitor lands in place (or stops, on the ground)."""
        self._operator_land = True

    def request_operator_stop(self) -> None:
        """Ctrl-C or the e-stop key: the safety monitor turns it into an emergency stop."""
        self._operator_stop = True

    def _on_transition(self, now: float, source: Phase, target: Phase, condition: str,
                       x: np.ndarray | None, pp: np.ndarray | None,
                       pv: np.ndarray | None) -> None:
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
        if target == Phase.TOUCHDOWN and x is not None and pp is not None and pv is not None:
            heading = math.atan2(pv[0][1], pv[0][0]) if math.hypot(pv[0][0], pv[0][1]) > 1e-3 \
                else 0.0
            off = deck_frame_offset((x[0], x[1]), (pp[0][0], pp[0][1]), heading)
            rel = x[3:6] - pv[0]
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(x[6]) * math.cos(x[7])))))
            self.landing = LandingEstimate(now, (float(off[0]), float(off[1])),
                                           (float(math.hypot(rel[0], rel[1])), float(-rel[2])),
                                           tilt)

    # ---- control ----------------------------------------------------------------------
    def _preview(self, g: Guidance, pp: np.ndarray | None, pv: np.ndarray | None,
                 pa: np.ndarray | None) -> TargetPreview:
        n = self.N + 1
        tk = self._tk
        if g.mode in (GuidanceMode.TRACK_DECK, GuidanceMode.MOTORS_IDLE) and pp is not None \
                and pv is not None and pa is not None:
            height = g.height_above_deck_m if g.height_above_deck_m is not None else 0.0
            sink = 0.0
            if g.target_vel_mps is not None:
                sink = max(0.0, float(pv[0][2]) - g.target_vel_mps[2])
            h = np.maximum(height - sink * tk, 0.0)
            pos = pp.copy()
            pos[:, 2] += h
            vel = pv.copy()
            vel[:, 2] -= np.where(h > 0, sink, 0.0)
            return TargetPreview(pos=pos, vel=vel, acc=pa.copy(), floor_z=pp[:, 2] - 0.01)
        assert g.target_m is not None
        p0 = np.asarray(g.target_m, float)
        v0 = np.asarray(g.target_vel_mps if g.target_vel_mps is not None else (0, 0, 0), float)
        pos = p0 + tk[:, None] * v0
        pos[:, 2] = np.maximum(pos[:, 2], self.cfg.floor_z_m)
        return TargetPreview(pos=pos, vel=np.tile(v0, (n, 1)), acc=np.zeros((n, 3)),
                             floor_z=np.full(n, self.cfg.floor_z_m - 0.01))

    def _control(self, g: Guidance, x: np.ndarray | None, pp: np.ndarray | None,
                 pv: np.ndarray | None, pa: np.ndarray | None, now: float
                 ) -> tuple[MpcResult | None, Command]:
        if g.mode in (GuidanceMode.IDLE, GuidanceMode.STOP) or x is None:
            if isinstance(self.mpc, AttitudeMpc):
                self.mpc.reset()
            else:
                self.mpc.u_prev = self.model.trim_u.copy()
            self._u_applied = np.zeros(4)
            return None, STOP_COMMAND
        if g.mode == GuidanceMode.MOTORS_IDLE:
            g = Guidance(GuidanceMode.TRACK_DECK, g.target_m, g.target_vel_mps, 0.0)
            if pp is None or x[2] - pp[0][2] < TOUCHED_M:
                return None, self._idle_command(now)  # on the deck: level, motors winding down
        fail = self.faults is not None and self.faults.solver_fails(now)
        target = self._preview(g, pp, pv, pa)
        self._warm_target = target
        result = self.mpc.step(x, target, force_failure=fail)
        cap = self._thrust_cap(now)
        if isinstance(self.mpc, AttitudeMpc):
            cmd = self._attitude_model_command(result, x, cap)
            u_each = float(self.vehicle.command_for_thrust(cmd.thrust_n / 4.0))
            self._u_applied = np.full(4, u_each)
            return result, cmd
        self._u_applied = result.u.copy()
        if self.cfg.actuation == Actuation.MOTORS:
            u = result.u
            if cap is not None:
                # Take the excess collective thrust off all four motors alike, so the torque
                # differential (the attitude control) survives the cap.
                f = np.asarray(self.vehicle.thrust_n(u), float)
                f = np.maximum(f - max(0.0, float(f.sum()) - cap) / 4.0, 0.0)
                u = np.asarray(self.vehicle.command_for_thrust(f), float)
            return result, Command(CommandKind.MOTORS, motors=tuple(float(v) for v in u))  # type: ignore[arg-type]
        return result, self._attitude_command(result, cap)

    def _thrust_cap(self, now: float) -> float | None:
        """In TOUCHDOWN the collective thrust is capped by a ramp from a fraction of hover
        thrust to 0 over ``touchdown_idle_s``: the motors go to idle over the deck."""
        if self.mission.phase != Phase.TOUCHDOWN:
            return None
        frac = 1.0 - (now - self._phase_t) / self.cfg.mission.touchdown_idle_s
        return max(0.0, frac) * self.cfg.touchdown_thrust_fraction * self._hover_n

    def _idle_command(self, now: float) -> Command:
        cap = self._thrust_cap(now) or 0.0
        if self.cfg.actuation == Actuation.MOTORS:
            u = float(self.vehicle.command_for_thrust(cap / 4.0)) if cap > 0 else 0.0
            return Command(CommandKind.MOTORS, motors=(u, u, u, u))
        return Command(CommandKind.ATTITUDE, thrust_n=cap)

    def _attitude_model_command(self, result: MpcResult, x: np.ndarray, cap: float | None
                                ) -> Command:
        """The attitude MPC's own inputs: roll and pitch setpoints, the collective thrust for
        its vertical acceleration, and a yaw rate that holds yaw at 0."""
        assert isinstance(self.mpc, AttitudeMpc)
        u = result.u
        if result.applied == Applied.HOLD and self._last_cmd.kind == CommandKind.ATTITUDE:
            last = self._last_cmd
            thrust = last.thrust_n if cap is None else min(cap, last.thrust_n)
            return Command(CommandKind.ATTITUDE, roll_rad=last.roll_rad,
                           pitch_rad=last.pitch_rad, yaw_rate_rads=last.yaw_rate_rads,
                           thrust_n=thrust)
        roll, pitch, thrust = self.mpc.setpoint(u)
        if cap is not None:
            thrust = min(thrust, cap)
        return Command(CommandKind.ATTITUDE, roll_rad=roll, pitch_rad=pitch,
                       yaw_rate_rads=self.mpc.yaw_rate(float(x[8])), thrust_n=thrust)

    def _attitude_command(self, result: MpcResult, cap: float | None) -> Command:
        """The planned attitude ``lookahead`` steps ahead, the predicted yaw rate, and the
        collective thrust T = sum f(u_i) of the command just computed."""
        j = min(self.cfg.attitude_lookahead, self.N)
        pred = result.predicted_x
        thrust = float(np.sum(self.vehicle.thrust_n(result.u)))
        if cap is not None:
            thrust = min(thrust, cap)
        if result.applied == Applied.HOLD and self._last_cmd.kind == CommandKind.ATTITUDE:
            last = self._last_cmd
            return Command(CommandKind.ATTITUDE, roll_rad=last.roll_rad, pitch_rad=last.pitch_rad,
                           yaw_rate_rads=last.yaw_rate_rads, thrust_n=min(thrust, last.thrust_n
                                                                          if cap else thrust))
        return Command(CommandKind.ATTITUDE, roll_rad=float(pred[j, 6]),
                       pitch_rad=float(pred[j, 7]), yaw_rate_rads=float(pred[1, 11]),
                       thrust_n=thrust)

    def _override(self, cmd: Command, action: SafetyAction) -> Command:
        """Last stage: may only reduce authority."""
        if action == SafetyAction.EMERGENCY_STOP:
            return Command(CommandKind.EMERGENCY_STOP)
        if action == SafetyAction.STOP:
            return STOP_COMMAND
        if cmd.kind != CommandKind.ATTITUDE:
            return cmd
        out = override_attitude_setpoint(cmd.roll_rad, cmd.pitch_rad, cmd.yaw_rate_rads,
                                         cmd.thrust_n, action, self.cfg.safety,
                                         fallback_thrust_n=self._hover_n)
        return Command(CommandKind.ATTITUDE, roll_rad=out.roll_rad, pitch_rad=out.pitch_rad,
                       yaw_rate_rads=out.yaw_rate_rads, thrust_n=out.thrust_n)

    # ---- real time --------------------------------------------------------------------
    def run(self, clock: Clock, should_stop: Callable[[], bool] = lambda: False,
            should_land: Callable[[], bool] = lambda: False) -> None:
        """Tick at 1 / Ts on ``clock`` until LANDED/STOPPED or ``max_duration_s``.

        A stage that raises never ends the loop: the tick is logged, a level hover setpoint
        holds the vehicle, and after ``MAX_FAILED_TICKS`` failures in a row the motors stop.
        """
        self._realtime = True
        if self.warm_up_lead_s > 0:
            self.prepare_warm_up()
        t_next = clock.now()
        t_end = t_next + self.cfg.max_duration_s
        failed = 0
        while not self.done:
            now = clock.now()
            if should_stop():
                self.request_operator_stop()
            elif should_land():
                self.request_operator_land()
            if now >= t_end:
                self.event(now, "timeout", {"after_s": self.cfg.max_duration_s})
                break
            recent = self.stats.compute_ms[-COMPUTE_LEAD_WINDOW:]
            self._compute_lead_s = statistics.median(recent) / 1e3 if recent else 0.0
            try:
                self.tick(now, lateness_s=max(0.0, now - t_next))
                failed = 0
            except Exception as exc:  # any stage: degrade, log, keep the loop alive
                failed += 1
                self.stage_failures += 1
                self.event(now, "stage_exception", {"error": f"{type(exc).__name__}: {exc}",
                                                    "in_a_row": failed})
                # On the ground (PREFLIGHT, LANDED, STOPPED) a failed tick must not start the
                # motors: a hover setpoint there would lift the drone off unguided.
                on_ground = self.mission.phase not in AIRBORNE_PHASES
                self.io.send(STOP_COMMAND if on_ground or failed >= MAX_FAILED_TICKS
                             else self._level_hold())
            t_next += self.ts
            if clock.now() > t_next + 5 * self.ts:  # a long stall: do not try to catch up
                t_next = clock.now()
            # A tick already due (this one overran) starts at once: no warm-up delays it.
            if self.fuse_after_tick and self.warm_up_lead_s > 0 and \
                    clock.now() < t_next - self.warm_up_lead_s:
                self._fuse_ahead_timed(clock, t_next)
            if self.warm_up_lead_s > 0 and clock.now() < t_next - self.warm_up_lead_s:
                clock.wait_until(t_next - self.warm_up_lead_s)
                self._warm_up_then_hold(clock, t_next)
            clock.wait_until(t_next)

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
        if self._fix is not None and self._prepared is None:
            self._platform_preview(t_state)
        obs = self._obs
        if self.pipeline is not None and obs is not None and obs.finite:
            self.pipeline.predict(obs.state, obs.sample_t_s, t_state, obs.uplink_delay_s,
                                  self.cfg.floor_z_m)
        findings(sin, self.cfg.safety)
        preflight_checks(sin, self.cfg.safety)
        mission_step(mission, mi, self.cfg.mission)
        if self._warm_target is not None and isinstance(self.mpc, AttitudeMpc):
            self.mpc.reference(self._warm_target)
        warm_filter = getattr(self.platform, "warm_up", None)
        if warm_filter is not None:
            warm_filter()
        qp = getattr(self.mpc, "qp", None)
        if qp is not None:
            qp.warm_up()

    def prepare_warm_up(self) -> None:
        """Build what :meth:`warm_up` needs before the first tick (the MPC's scratch QP)."""
        qp = getattr(self.mpc, "qp", None)
        if qp is not None:
            qp.prepare_warm_up()

    def _warm_up_then_hold(self, clock: Clock, t_next: float) -> None:
        """:meth:`fuse_ahead` (timed into ``stats.pre_tick_ms``; unless ``fuse_after_tick``
        did it already), :meth:`warm_up` if the fusion left time for it, then wait for
        ``t_next`` without sleeping (a sleep would lose what the warm-up brought back). A
        warm-up or fusion that raises is logged and switches both off for the rest of the
        flight (the tick then fuses its own fix, as in lock-step)."""
        if not self.fuse_after_tick and not self._fuse_ahead_timed(clock, t_next):
            return
        try:
            if clock.now() < t_next - 0.5 * self.warm_up_lead_s:
                self.warm_up()
        except Exception as exc:  # any stage: the flight goes on cold
            self._warm_up_off(clock, exc)
            return
        deadline = time.perf_counter() + self.warm_up_lead_s  # never spin longer than the lead
        while clock.now() < t_next and time.perf_counter() < deadline:
            pass

    def _fuse_ahead_timed(self, clock: Clock, t_next: float) -> bool:
        """:meth:`fuse_ahead`, timed into ``stats.pre_tick_ms``; False (and the warm-up and
        fusing ahead off for the flight) if it raised."""
        try:
            t0 = time.perf_counter()
            self.fuse_ahead(t_next)
            self.stats.pre_tick_ms.append((time.perf_counter() - t0) * 1e3)
            return True
        except Exception as exc:  # the tick fuses its own fix from now on, as in lock-step
            self._warm_up_off(clock, exc)
            return False

    def _warm_up_off(self, clock: Clock, exc: Exception) -> None:
        self.warm_up_lead_s = 0.0
        self._fused_ahead = False
        self.event(clock.now(), "warm_up_failed", {"error": f"{type(exc).__name__}: {exc}"})

    fuse_after_tick = False
    """Fuse the next tick's platform fix right after this tick (True) instead of in the
    warm-up window just before the next (False): for the 10 Hz beacon's turn UKF and route
    model, whose fix costs 1.5-3.6 ms there (longer than the window: the next tick started
    up to 1.5 ms late); set in ``__init__``."""
    warm_up_lead_s = WARM_UP_LEAD_S
    """How long before each real-time tick :meth:`warm_up` starts [s]; 0 turns it off."""
    _warm_inputs: tuple[float, SafetyInputs, MissionState, MissionInputs] | None = None
    _fused_ahead = False
    _prepared: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None
    """(start time, pos, vel, acc): the preview :meth:`fuse_ahead` made for the next tick."""
    _prepared_deck: tuple[float, np.ndarray] | None = None
    """(start time, running peak of |a_xy| at 50 ms steps) made for the next tick's
    :meth:`_deck_acc`."""
    _warm_target: TargetPreview | None = None
    stage_failures = 0
    _overrun_streak = 0
    _realtime = False
    _uplink_s = 0.0
    _x_est_t = 0.0
    _compute_lead_s = 0.0
    """In real time the setpoint leaves a tick's compute time after the tick's clock reading
    (median of the last COMPUTE_LEAD_WINDOW ticks): the state is predicted that much further.
    Lock-step ticks take no simulated time, so there it stays 0."""
    realtime_priority: dict[str, Any] | None = None
    """What the real-time run got (flightctl.realtime): applied, priority, reason."""
    faults: ComputeHooks | None = None
    """Injected compute faults (``flightctl.faults.inject.ComputeFaults`` plugs in here);
    None in every flight."""

    def _level_hold(self) -> Command:
        if self.cfg.actuation == Actuation.MOTORS:
            u = float(self.model.trim_u[0])
            return Command(CommandKind.MOTORS, motors=(u, u, u, u))
        return Command(CommandKind.ATTITUDE, thrust_n=self._hover_n)


MAX_FAILED_TICKS = 50
COMPUTE_LEAD_WINDOW = 20
OVERRUN_STREAK = 10   # ticks over budget in a row that raise an ``overrun_streak`` event
DECK_ACC_PHASES = (Phase.DESCEND, Phase.TOUCHDOWN)   # the phases that check the deck is calm
DECK_ACC_STEP_S = 0.05   # the touchdown window's prediction step
TOUCHED_M = 0.005   # height above the deck below which TOUCHDOWN stops planning


def _pad4(v: np.ndarray) -> np.ndarray:
    """Commands for the log's four u/du columns (the attitude MPC has three inputs)."""
    out = np.full(4, np.nan)
    out[: v.size] = v
    return out
