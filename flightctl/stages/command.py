"""The command stage: the mission's guidance -> the target preview -> the MPC -> the setpoint
-> the safety override -> what goes on the wire.

Two planners share one interface (:class:`Planner`): the attitude MPC on the identified
attitude loop (roll, pitch, yaw rate and collective thrust for its plan), and the motor-level
MPC (motor commands in lock-step, or under attitude actuation its predicted attitude and
collective thrust). In TOUCHDOWN the collective thrust is capped by a ramp from a fraction of
hover thrust to 0 over ``touchdown_idle_s``. The override may only reduce authority. On the
wire an attitude command's thrust is divided by the learnt thrust scale
(:mod:`flightctl.estimation.thrust_scale`): the loop plans in effective thrust.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any, Protocol

import numpy as np

from flightctl.control.attitude_mpc import AttitudeMpc
from flightctl.control.mpc import Applied, MpcController, MpcResult
from flightctl.control.reference import TargetPreview
from flightctl.estimation.motor_pipeline import MotorPipeline
from flightctl.estimation.pipeline import SetpointPipeline
from flightctl.estimation.thrust_scale import ThrustScaleEstimator
from flightctl.flightconfig import Actuation, FlightConfig
from flightctl.mission import (
    Guidance,
    GuidanceMode,
    MissionInputs,
    MissionState,
    Phase,
    takeoff_guidance,
)
from flightctl.model.linear import LinearModel
from flightctl.safety import SafetyAction, override_attitude_setpoint
from flightctl.stages.records import VehicleIO
from flightctl.types import STOP_COMMAND, Command, CommandKind
from flightctl.vehicle import Vehicle

TOUCHED_M = 0.005   # height above the deck below which TOUCHDOWN stops planning


class Planner(Protocol):
    """An MPC as the command stage drives it."""

    N: int

    @property
    def failures_in_row(self) -> int: ...
    def idle(self) -> None: ...
    def step(self, x: np.ndarray, target: TargetPreview, fail: bool) -> MpcResult: ...
    def command(self, result: MpcResult, x: np.ndarray, cap: float | None,
                last: Command) -> tuple[Command, np.ndarray]: ...
    def rehearse(self, x: np.ndarray, target: TargetPreview) -> Any: ...
    def prepare_reference(self, acc: np.ndarray) -> None: ...
    def prepare_warm_up(self) -> None: ...
    def warm_up(self, target: TargetPreview | None) -> None: ...


def _held(last: Command, thrust: float) -> Command:
    return Command(CommandKind.ATTITUDE, roll_rad=last.roll_rad, pitch_rad=last.pitch_rad,
                   yaw_rate_rads=last.yaw_rate_rads, thrust_n=thrust)


class AttitudePlanner:
    """The attitude MPC; its command is its own first input."""

    def __init__(self, vehicle: Vehicle, cfg: FlightConfig) -> None:
        self.vehicle = vehicle
        self.mpc = AttitudeMpc(vehicle, cfg.attitude_loop, cfg.attitude_mpc)
        self.mpc.predict_states = False
        self.N = self.mpc.N

    @property
    def failures_in_row(self) -> int:
        return self.mpc.failures_in_row

    def idle(self) -> None:
        self.mpc.reset()

    def step(self, x: np.ndarray, target: TargetPreview, fail: bool) -> MpcResult:
        return self.mpc.step(x, target, force_failure=fail)

    def command(self, result: MpcResult, x: np.ndarray, cap: float | None,
                last: Command) -> tuple[Command, np.ndarray]:
        """Roll and pitch setpoints, the collective thrust for the plan's vertical
        acceleration, a yaw rate that holds yaw at 0 (a held plan repeats the last command);
        the motor commands that thrust means, for the vehicle filter."""
        if result.applied == Applied.HOLD and last.kind == CommandKind.ATTITUDE:
            cmd = _held(last, last.thrust_n if cap is None else min(cap, last.thrust_n))
        else:
            roll, pitch, thrust = self.mpc.setpoint(result.u)
            if cap is not None:
                thrust = min(thrust, cap)
            cmd = Command(CommandKind.ATTITUDE, roll_rad=roll, pitch_rad=pitch,
                          yaw_rate_rads=self.mpc.yaw_rate(float(x[8])), thrust_n=thrust)
        u_each = float(self.vehicle.command_for_thrust(cmd.thrust_n / 4.0))
        return cmd, np.full(4, u_each)

    def rehearse(self, x: np.ndarray, target: TargetPreview) -> Any:
        return self.mpc.rehearse(x, target)

    def prepare_reference(self, acc: np.ndarray) -> None:
        self.mpc.prepare_reference(acc)

    def prepare_warm_up(self) -> None:
        self.mpc.qp.prepare_warm_up()

    def warm_up(self, target: TargetPreview | None) -> None:
        if target is not None:
            self.mpc.reference(target)
        self.mpc.qp.warm_up()


class MotorPlanner:
    """The motor-level MPC: motor commands, or its predicted attitude ``lookahead`` steps
    ahead with the collective thrust T = sum f(u_i) under attitude actuation."""

    def __init__(self, vehicle: Vehicle, model: LinearModel, cfg: FlightConfig) -> None:
        self.vehicle, self.trim_u = vehicle, model.trim_u
        self.motors = cfg.actuation == Actuation.MOTORS
        self.lookahead = cfg.attitude_lookahead
        self.mpc = MpcController(vehicle, model, cfg.mpc)
        self.N = self.mpc.N

    @property
    def failures_in_row(self) -> int:
        return self.mpc.failures_in_row

    def idle(self) -> None:
        self.mpc.u_prev = self.trim_u.copy()

    def step(self, x: np.ndarray, target: TargetPreview, fail: bool) -> MpcResult:
        return self.mpc.step(x, target, force_failure=fail)

    def command(self, result: MpcResult, x: np.ndarray, cap: float | None,
                last: Command) -> tuple[Command, np.ndarray]:
        u_applied = result.u.copy()
        if self.motors:
            u = result.u
            if cap is not None:
                # Take the excess collective thrust off all four motors alike, so the torque
                # differential (the attitude control) survives the cap.
                f = np.asarray(self.vehicle.thrust_n(u), float)
                f = np.maximum(f - max(0.0, float(f.sum()) - cap) / 4.0, 0.0)
                u = np.asarray(self.vehicle.command_for_thrust(f), float)
            motors = (float(u[0]), float(u[1]), float(u[2]), float(u[3]))
            return Command(CommandKind.MOTORS, motors=motors), u_applied
        j = min(self.lookahead, self.N)
        pred = result.predicted_x
        thrust = float(np.sum(self.vehicle.thrust_n(result.u)))
        if cap is not None:
            thrust = min(thrust, cap)
        if result.applied == Applied.HOLD and last.kind == CommandKind.ATTITUDE:
            return _held(last, min(thrust, last.thrust_n if cap else thrust)), u_applied
        return Command(CommandKind.ATTITUDE, roll_rad=float(pred[j, 6]),
                       pitch_rad=float(pred[j, 7]), yaw_rate_rads=float(pred[1, 11]),
                       thrust_n=thrust), u_applied

    def rehearse(self, x: np.ndarray, target: TargetPreview) -> Any:
        return self.mpc.rehearse(x, target)

    def prepare_reference(self, acc: np.ndarray) -> None:
        return None   # the motor-level MPC has no attitude reference to prepare

    def prepare_warm_up(self) -> None:
        self.mpc.qp.prepare_warm_up()

    def warm_up(self, target: TargetPreview | None) -> None:
        self.mpc.qp.warm_up()


class CommandStage:
    """The stage of the module docstring; ``u_applied`` is the motor-level view of the last
    command (the vehicle filter's input), ``last`` the last command before the wire."""

    def __init__(self, vehicle: Vehicle, cfg: FlightConfig, planner: Planner,
                 trim_u: np.ndarray, pipeline: SetpointPipeline | None,
                 thrust_scale: ThrustScaleEstimator | None, ts: float,
                 motor_pipeline: MotorPipeline | None = None) -> None:
        self.vehicle, self.cfg, self.planner = vehicle, cfg, planner
        self.pipeline, self.thrust_scale = pipeline, thrust_scale
        self.motor_pipeline = motor_pipeline
        self.hover_n = vehicle.mass_kg * vehicle.gravity_mps2
        self.u_applied = trim_u.copy()
        self.last = STOP_COMMAND
        self.warm_target: TargetPreview | None = None
        self.takeoff_plan_ok = False
        """The last PREFLIGHT tick's takeoff plan solved (:meth:`plan_takeoff`)."""
        self._takeoff_plan_status: str | None = None
        self._tk = np.arange(planner.N + 1) * ts   # the preview's times from now
        self._tk.flags.writeable = False

    def control(self, g: Guidance, x: np.ndarray | None, deck: tuple[Any, Any, Any],
                now: float, phase: Phase, phase_t: float, solver_fails: Callable[[], bool]
                ) -> tuple[MpcResult | None, Command]:
        """Plan for guidance ``g`` from ``x`` over the deck preview ``deck`` (pp, pv, pa)."""
        pp = deck[0]
        if g.mode in (GuidanceMode.IDLE, GuidanceMode.STOP) or x is None:
            self.planner.idle()
            self.u_applied = np.zeros(4)
            return None, STOP_COMMAND
        if g.mode == GuidanceMode.MOTORS_IDLE:
            g = Guidance(GuidanceMode.TRACK_DECK, g.target_m, g.target_vel_mps, 0.0)
            if pp is None or x[2] - pp[0][2] < TOUCHED_M:
                return None, self._idle_command(now, phase, phase_t)  # level, winding down
        fail = solver_fails()
        target = self.target_preview(g, *deck)
        self.warm_target = target
        result = self.planner.step(x, target, fail)
        cmd, self.u_applied = self.planner.command(result, x,
                                                   self._thrust_cap(now, phase, phase_t),
                                                   self.last)
        return result, cmd

    def plan_takeoff(self, now: float, x: np.ndarray | None, mission: MissionState,
                     mi: MissionInputs, deck: tuple[Any, Any, Any],
                     event: Callable[[float, str, dict[str, Any]], None]) -> None:
        """PREFLIGHT: solve the takeoff the vehicle would fly if the next tick took off (the
        mission's takeoff guidance from here, the same ``u_prev``), apply nothing, and let the
        next tick's preflight check read whether it solved. The first airborne tick then
        starts from this solution (about 10 ADMM iterations instead of 95 from zero) with its
        code warm, and the motors never start under a planner that cannot solve that tick."""
        if x is None:  # no estimate yet: nothing to plan from (the telemetry check says so)
            self.takeoff_plan_ok = False
            return
        target = self.target_preview(takeoff_guidance(mission, mi, self.cfg.mission), *deck)
        self.warm_target = target
        sol = self.planner.rehearse(x, target)
        if not sol.ok and sol.status != self._takeoff_plan_status:  # once per cause
            event(now, "takeoff_plan_failed", {"status": sol.status})
        self.takeoff_plan_ok, self._takeoff_plan_status = sol.ok, sol.status

    def target_preview(self, g: Guidance, pp: np.ndarray | None, pv: np.ndarray | None,
                       pa: np.ndarray | None) -> TargetPreview:
        """The guidance over the horizon: the deck's preview raised by the height above it
        (sinking at the guidance's rate relative to the deck), or a point moving at the
        guidance's velocity, kept above the floor."""
        n = self.planner.N + 1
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

    def _thrust_cap(self, now: float, phase: Phase, phase_t: float) -> float | None:
        if phase != Phase.TOUCHDOWN:
            return None
        frac = 1.0 - (now - phase_t) / self.cfg.mission.touchdown_idle_s
        return max(0.0, frac) * self.cfg.touchdown_thrust_fraction * self.hover_n

    def _idle_command(self, now: float, phase: Phase, phase_t: float) -> Command:
        cap = self._thrust_cap(now, phase, phase_t) or 0.0
        if self.cfg.actuation == Actuation.MOTORS:
            u = float(self.vehicle.command_for_thrust(cap / 4.0)) if cap > 0 else 0.0
            return Command(CommandKind.MOTORS, motors=(u, u, u, u))
        return Command(CommandKind.ATTITUDE, thrust_n=cap)

    def override(self, cmd: Command, action: SafetyAction) -> Command:
        """Last stage before the wire: may only reduce authority."""
        if action == SafetyAction.EMERGENCY_STOP:
            return Command(CommandKind.EMERGENCY_STOP)
        if action == SafetyAction.STOP:
            return STOP_COMMAND
        if cmd.kind != CommandKind.ATTITUDE:
            return cmd
        out = override_attitude_setpoint(cmd.roll_rad, cmd.pitch_rad, cmd.yaw_rate_rads,
                                         cmd.thrust_n, action, self.cfg.safety,
                                         fallback_thrust_n=self.hover_n)
        return Command(CommandKind.ATTITUDE, roll_rad=out.roll_rad, pitch_rad=out.pitch_rad,
                       yaw_rate_rads=out.yaw_rate_rads, thrust_n=out.thrust_n)

    def send(self, io: VehicleIO, cmd: Command, sent_s: float, uplink_s: float) -> None:
        """Record ``cmd`` in the setpoint pipeline as sent at ``sent_s`` and send it with its
        thrust corrected by the thrust scale."""
        if self.pipeline is not None:
            if cmd.kind == CommandKind.ATTITUDE:
                self.pipeline.record(sent_s, cmd.roll_rad, cmd.pitch_rad, cmd.thrust_n)
            else:
                self.pipeline.record(sent_s, None, None, 0.0)
        if self.motor_pipeline is not None:
            self.motor_pipeline.record(sent_s, np.asarray(cmd.motors, float)
                                       if cmd.kind == CommandKind.MOTORS and cmd.motors
                                       is not None else np.zeros(4))
        wire = cmd
        if self.thrust_scale is not None and cmd.kind == CommandKind.ATTITUDE:
            wire = replace(cmd, thrust_n=self.thrust_scale.correct(cmd.thrust_n))
            self.thrust_scale.sent(sent_s + uplink_s, wire.thrust_n)
        io.send(wire)
        self.last = cmd

    def level_hold(self, trim_u: np.ndarray) -> Command:
        """What a failed tick sends in the air: level at hover thrust."""
        if self.cfg.actuation == Actuation.MOTORS:
            u = float(trim_u[0])
            return Command(CommandKind.MOTORS, motors=(u, u, u, u))
        return Command(CommandKind.ATTITUDE, thrust_n=self.hover_n)

