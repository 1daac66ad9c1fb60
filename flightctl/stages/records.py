"""What the flight loop exchanges with the outside: the vehicle and platform I/O it reads and
writes, the clock it runs on, the hooks a fault injector plugs in, and what one tick leaves in
the flight log (SI; world ENU, body FLU)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from flightctl.control.mpc import PlannedPath
from flightctl.mission import Guidance
from flightctl.types import Command, PlatformFix, VehicleObservation

NAN3 = (math.nan,) * 3


class VehicleIO(Protocol):
    def observe(self) -> VehicleObservation | None: ...
    def send(self, cmd: Command) -> None: ...
    @property
    def link_ok(self) -> bool: ...


class PlatformFeed(Protocol):
    """The newest platform fix. A feed may also offer ``drain_events() -> [(t, kind, data)]``
    (the beacon bridge's alarms), which the loop writes to the event log."""

    def latest(self) -> PlatformFix | None: ...


class Clock(Protocol):
    def now(self) -> float: ...
    def wait_until(self, t: float) -> None: ...


class ComputeHooks(Protocol):
    """What a fault injector plugs into the loop from outside: called once a tick after the
    mission step and before the controller, and asked whether this tick's solve must fail."""

    def before_control(self, now: float, phase: str) -> None: ...

    def solver_fails(self, now: float) -> bool: ...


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
    preview_pos: np.ndarray | None = None   # the platform prediction over the horizon (N+1, 3)
    plan_pos: np.ndarray | None = None      # the MPC's predicted positions (N+1, 3; NaN rows:
    # not computed, the loop does not need them: ``plan`` computes them when asked)
    plan: PlannedPath | None = None


@dataclass
class LandingEstimate:
    """The loop's own view of the touchdown (the SITL's ground truth may replace it)."""

    t_s: float
    offset_m: tuple[float, float]
    rel_speed_mps: tuple[float, float]
    tilt_deg: float


OVERRUN_STREAK = 10   # ticks over budget in a row that raise an ``overrun_streak`` event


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
    overrun_streak: int = 0

    def add_tick(self, compute_s: float, cpu_s: float, lateness_s: float, budget_s: float
                 ) -> bool:
        """Count one tick; True when it completes a streak of OVERRUN_STREAK overruns."""
        self.ticks += 1
        self.compute_ms.append(compute_s * 1e3)
        self.compute_cpu_ms.append(cpu_s * 1e3)
        self.lateness_ms.append(lateness_s * 1e3)
        over = compute_s > budget_s
        self.overruns += over
        self.overrun_streak = self.overrun_streak + 1 if over else 0
        return self.overrun_streak == OVERRUN_STREAK


def pad4(v: np.ndarray) -> np.ndarray:
    """Commands for the log's four u/du columns (the attitude MPC has three inputs)."""
    out = np.full(4, np.nan)
    out[: v.size] = v
    return out


def _vec(v: Any, n: int = 3) -> np.ndarray:
    return np.asarray(v, float).copy() if v is not None else np.full(n, np.nan)


def tick_record(t: float, phase: str, x: np.ndarray | None, obs: VehicleObservation | None,
                telemetry_age_s: float, fix: PlatformFix | None, pp: np.ndarray | None,
                pv: np.ndarray | None, platform_age_s: float, guidance: Guidance,
                result: Any, cmd: Command, action: str, compute_s: float,
                lateness_s: float) -> TickRecord:
    """The log row of one tick (``result`` the MPC's, or None when it did not plan)."""
    target_pos = guidance.target_m if guidance.target_m is not None else NAN3
    target_vel = guidance.target_vel_mps if guidance.target_vel_mps is not None else NAN3
    return TickRecord(
        t=t, phase=phase, x_est=_vec(x, 12), meas=_vec(obs.state if obs else None, 12),
        telemetry_age_s=telemetry_age_s, vbat_v=obs.vbat_v if obs is not None else math.nan,
        fix_pos=_vec(fix.pos if fix else None), fix_vel=_vec(fix.vel if fix else None),
        fix_t=fix.t_s if fix is not None else math.nan,
        platform_pos=_vec(pp[0] if pp is not None else None),
        platform_vel=_vec(pv[0] if pv is not None else None),
        platform_age_s=platform_age_s, target_pos=np.asarray(target_pos, float),
        target_vel=np.asarray(target_vel, float),
        applied=result.applied.value if result else "none",
        solver_status=result.solver_status if result else "none",
        iterations=result.iterations if result else 0,
        solve_ms=result.solve_time_s * 1e3 if result else 0.0,
        u=pad4(result.u) if result else np.zeros(4),
        du=pad4(result.du) if result else np.zeros(4), command=cmd,
        safety_action=action, compute_ms=compute_s * 1e3, lateness_ms=lateness_s * 1e3,
        preview_pos=pp, plan_pos=result.predicted_x[:, :3] if result else None,
        plan=result.plan if result else None)
