"""Lock-step closed loop: plant, platform, measurements, estimators and the MPC, no sockets.

Each control tick (Ts, default 10 ms): measure the vehicle and the platform (with the chosen
noise profile), filter, predict the platform over the horizon, solve the MPC, then hold the
command on the plant for Ts (RK4 at 1 kHz). The controller sees the platform only through its
current measured position and velocity, never the path's future.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flightctl.control.condensed import without_time_limit
from flightctl.control.config import MpcConfig
from flightctl.control.mpc import Applied, MpcController
from flightctl.control.reference import PreviewSmoother, TargetPreview
from flightctl.estimation.cv import ConstantVelocityPredictor
from flightctl.estimation.platform import PlatformPredictor
from flightctl.estimation.route import RoutePredictor
from flightctl.estimation.turn import TurnFilterConfig, TurnPredictor
from flightctl.estimation.vehicle_kf import VehicleKalmanFilter
from flightctl.model.linear import hover_model
from flightctl.realtime import TickTimer, single_threaded_blas
from flightctl.vehicle import Vehicle
from sim.beacon import BeaconConfig, DelayedFixFeed
from sim.paths import PlatformPath
from sim.plant import QuadrotorPlant

NOISE_PROFILES = {
    "none": (0.0, 0.0),
    "seed": (0.05, 0.01),  # sigma position [m], velocity [m/s] (erratum 10: standard deviations)
}

CONVERGED_POS_M = 0.05
CONVERGED_VEL_MPS = 0.1
DIVERGED_M = 10.0


@dataclass(frozen=True)
class LockstepConfig:
    """One lock-step run. Offsets and heights are metres in world ENU."""

    duration_s: float = 10.0
    start_offset_m: tuple[float, float, float] = (-1.1, 0.0, 0.0)
    target_height_m: float = 0.0
    floor_clearance_m: float = 0.0
    noise: str = "none"
    seed: int = 0
    force_failures_at: tuple[int, ...] = ()
    beacon: BeaconConfig | None = None   # None: a fix every tick, with the noise profile
    platform_model: str = "route"        # with a beacon: route | turn | cv
    # Preview continuity across ticks and fixes (flightctl.control.reference.PreviewSmoother):
    # blend 1 = raw, only the acceleration bound. Measured on the 10 Hz ellipse: 0.3 kept one
    # seed of four from flipping with the old turn extrapolation; with the turn-rate prior
    # it costs about 1 cm, so both are raw by default.
    preview_blend: float = 1.0
    beacon_preview_blend: float = 1.0
    max_preview_acc_mps2: float | None = None  # None: g tan(the feedforward's tilt limit)
    turn_prior_tau_s: float | None = 0.1  # the turn model's turn-rate prior (None: w_dot)
    # OSQP's wall-clock limit is lifted (flightctl.control.condensed.without_time_limit) so a
    # run depends only on its seed; True keeps the configured limit (a real-time rehearsal).
    solver_time_limit: bool = False


@dataclass
class Trace:
    """Per-tick arrays of a run (rows = ticks)."""

    t: list[float] = field(default_factory=list)
    pos: list[np.ndarray] = field(default_factory=list)
    vel: list[np.ndarray] = field(default_factory=list)
    euler: list[np.ndarray] = field(default_factory=list)
    est_pos: list[np.ndarray] = field(default_factory=list)
    target_pos: list[np.ndarray] = field(default_factory=list)
    target_vel: list[np.ndarray] = field(default_factory=list)
    meas_pos: list[np.ndarray] = field(default_factory=list)
    u: list[np.ndarray] = field(default_factory=list)
    du: list[np.ndarray] = field(default_factory=list)
    solve_ms: list[float] = field(default_factory=list)
    compute_ms: list[float] = field(default_factory=list)
    compute_wall_ms: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    applied: list[str] = field(default_factory=list)
    platform_est: list[np.ndarray] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items()}


def convergence_metrics(t: np.ndarray, err: np.ndarray, vel_err: np.ndarray) -> dict[str, Any]:
    """Tracking metrics from per-tick 3D position error ``err`` (n, 3) and velocity error.

    converged_s: first time after which the horizontal error stays < 5 cm and the velocity
    error < 0.1 m/s until the end (None if never); rms over the last 3 s (3D).
    """
    dist = np.linalg.norm(err, axis=1)
    horiz = np.linalg.norm(err[:, :2], axis=1)
    verr = np.linalg.norm(vel_err, axis=1)
    inside = (horiz < CONVERGED_POS_M) & (verr < CONVERGED_VEL_MPS)
    converged_s = None
    if inside.size and inside[-1]:
        outside = np.flatnonzero(~inside)
        first = 0 if outside.size == 0 else int(outside[-1]) + 1
        converged_s = float(t[first])
    last = t >= t[-1] - 3.0 + 1e-9
    finite = np.all(np.isfinite(err))
    i_min = int(np.nanargmin(dist)) if dist.size else 0
    return {
        "converged_s": converged_s,
        "min_error_m": float(dist[i_min]),
        "t_min_error_s": float(t[i_min]),
        "rms_error_m": float(np.sqrt(np.mean(dist[last] ** 2))),
        "final_error_m": float(dist[-1]),
        "diverged": bool((not finite) or np.nanmax(dist) > DIVERGED_M),
    }


def percentiles_ms(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    return {"p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99)),
            "max": float(np.max(values))}


class LockstepRun:
    """Builds the world and the controller for one run; ``run()`` returns (metrics, trace)."""

    def __init__(self, vehicle: Vehicle, path: PlatformPath, mpc_cfg: MpcConfig,
                 cfg: LockstepConfig) -> None:
        if cfg.noise not in NOISE_PROFILES:
            raise ValueError(f"unknown noise profile {cfg.noise!r} "
                             f"(known: {', '.join(NOISE_PROFILES)})")
        if not cfg.solver_time_limit:
            mpc_cfg = mpc_cfg.with_(solver=without_time_limit(mpc_cfg.solver))
        self.vehicle, self.path, self.mpc_cfg, self.cfg = vehicle, path, mpc_cfg, cfg
        self.ts = mpc_cfg.ts_s
        self.model = hover_model(vehicle, self.ts)
        self.mpc = MpcController(vehicle, self.model, mpc_cfg)
        sp, sv = NOISE_PROFILES[cfg.noise]
        self.noise = (sp, sv)
        self.rng = np.random.default_rng(cfg.seed)
        self.vehicle_kf = (VehicleKalmanFilter(vehicle, self.ts, sp, sv) if sp > 0 or sv > 0
                           else None)
        self.platform = PlatformPredictor(self.ts, sp, sv)
        self.beacon: DelayedFixFeed | None = None
        self._fix_seq = -1
        self.beacon_platform: TurnPredictor | RoutePredictor | ConstantVelocityPredictor | None \
            = None
        if cfg.beacon is not None:
            b = cfg.beacon
            self.beacon = DelayedFixFeed(b, self._platform_truth)
            self.beacon_platform = make_beacon_predictor(cfg.platform_model, b,
                                                         cfg.turn_prior_tau_s)
        blend = cfg.preview_blend if cfg.beacon is None else cfg.beacon_preview_blend
        a_max = cfg.max_preview_acc_mps2
        if a_max is None:
            a_max = vehicle.gravity_mps2 * math.tan(mpc_cfg.ff_max_tilt_rad)
        self.smoother = PreviewSmoother(blend, a_max)
        self.plant = QuadrotorPlant(vehicle)
        start = path.sample(0.0).pos + np.array([0.0, 0.0, cfg.target_height_m])
        self.plant.state = self.plant.hover_state(start + np.asarray(cfg.start_offset_m))

    def _platform_truth(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        s = self.path.sample(t)
        return s.pos, s.vel

    def _platform_preview(self, t: float, p_pos: np.ndarray, p_vel: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The platform over the horizon: per-tick fixes through the constant-jerk filter, or
        the beacon's (late, sparse) fixes through the beacon predictor."""
        if self.beacon is None or self.beacon_platform is None:
            self.platform.update(p_pos, p_vel)
            return self.platform.predict(self.mpc.N)
        self.beacon.advance(t)
        fix = self.beacon.latest()
        if fix is not None and fix.seq != self._fix_seq:
            self._fix_seq = fix.seq
            self.beacon_platform.update(fix.t_s, np.asarray(fix.pos), np.asarray(fix.vel))
        if self.beacon_platform.t_fix is None:  # nothing yet: the path's start, at rest
            s = self.path.sample(0.0)
            n = self.mpc.N + 1
            return np.tile(s.pos, (n, 1)), np.zeros((n, 3)), np.zeros((n, 3))
        return self.beacon_platform.predict(t, self.mpc.N, self.ts)

    def _measure(self, pos: np.ndarray, vel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sp, sv = self.noise
        if sp > 0:
            pos = pos + self.rng.normal(0.0, sp, 3)
        if sv > 0:
            vel = vel + self.rng.normal(0.0, sv, 3)
        return pos, vel

    def vehicle_measurement(self) -> np.ndarray:
        s = self.plant.state
        pos, vel = self._measure(s.pos, s.vel)
        return np.concatenate([pos, vel, s.euler, s.rates])

    def run(self) -> tuple[dict[str, Any], Trace]:
        with single_threaded_blas():
            return self._run()

    def _run(self) -> tuple[dict[str, Any], Trace]:
        cfg = self.cfg
        steps = round(cfg.duration_s / self.ts)
        height = np.array([0.0, 0.0, cfg.target_height_m])
        trace = Trace()
        self._fix_seq = -1
        self.smoother.reset()
        u = self.mpc.u_prev.copy()
        overruns = overruns_wall = 0
        timer = TickTimer()
        for k in range(steps):
            t = k * self.ts
            truth = self.path.sample(t)
            meas = self.vehicle_measurement()
            p_pos, p_vel = self._measure(truth.pos, truth.vel)
            with timer:
                x_est = meas if self.vehicle_kf is None else self.vehicle_kf.update(meas, u)
                pp, pv, pa = self.smoother(*self._platform_preview(t, p_pos, p_vel))
                preview = TargetPreview(pos=pp + height, vel=pv, acc=pa,
                                        floor_z=pp[:, 2] + cfg.floor_clearance_m)
                res = self.mpc.step(x_est, preview, force_failure=k in cfg.force_failures_at)
            compute = timer.cpu_s
            overruns += compute > self.ts
            overruns_wall += timer.wall_s > self.ts
            u = res.u
            s = self.plant.state
            trace.t.append(t)
            trace.pos.append(s.pos.copy())
            trace.vel.append(s.vel.copy())
            trace.euler.append(s.euler)
            trace.est_pos.append(x_est[:3].copy())
            trace.target_pos.append(truth.pos + height)
            trace.target_vel.append(truth.vel.copy())
            trace.platform_est.append(pp[0].copy())
            trace.meas_pos.append(meas[:3].copy())
            trace.u.append(res.u.copy())
            trace.du.append(res.du.copy())
            trace.solve_ms.append(res.solve_time_s * 1e3)
            trace.compute_ms.append(compute * 1e3)
            trace.compute_wall_ms.append(timer.wall_s * 1e3)
            trace.iterations.append(res.iterations)
            trace.applied.append(res.applied.value)
            self.plant.advance(u, self.ts)
            if not np.all(np.isfinite(self.plant.state.pos)) or \
                    np.linalg.norm(self.plant.state.pos - truth.pos) > 10 * DIVERGED_M:
                break
        a = trace.arrays()
        metrics = convergence_metrics(a["t"], a["pos"] - a["target_pos"],
                                      a["vel"] - a["target_vel"])
        applied = a["applied"]
        metrics.update({
            "solve_ms": percentiles_ms(a["solve_ms"]),
            "compute_ms": percentiles_ms(a["compute_ms"]),
            "compute_wall_ms": percentiles_ms(a["compute_wall_ms"]),
            "overruns": int(overruns),
            "overruns_wall": int(overruns_wall),
            "failed_solves": int(self.mpc.failed_solves),
            "held_ticks": int(np.sum(applied == Applied.HOLD.value)),
            "fallback_ticks": int(np.sum(applied == Applied.FALLBACK.value)),
            "iterations_p50": float(np.median(a["iterations"])) if len(a["iterations"]) else 0,
            "steps": len(trace.t),
        })
        if self.beacon is not None:
            metrics["platform"] = self._platform_metrics(a)
        return metrics, trace

    def _platform_metrics(self, a: dict[str, np.ndarray]) -> dict[str, Any]:
        """How well the beacon predictor knew the deck (3D rms after the first second):
        ``estimate_rms_m`` the estimate at each fix's measurement time, fused up to that fix;
        ``ahead_50ms_rms_m`` its prediction 50 ms past the fix; ``now_rms_m`` the deck the
        MPC was given at each tick (k = 0 of the preview, from fixes 50-150 ms old)."""
        assert self.beacon is not None
        est = make_beacon_predictor(self.cfg.platform_model, self.cfg.beacon,  # type: ignore
                                    self.cfg.turn_prior_tau_s)
        post, ahead = [], []
        for m in self.beacon.delivered:
            if not est.update(m.t_s, m.pos, m.vel) or m.t_s < 1.0:
                continue
            p0, _, _ = est.predict(m.t_s, 5, 0.01)
            post.append(p0[0] - self.path.sample(m.t_s).pos)
            ahead.append(p0[5] - self.path.sample(m.t_s + 0.05).pos)
        late = a["t"] >= 1.0
        now_err = a["platform_est"][late] - (a["target_pos"][late]
                                             - np.array([0.0, 0.0, self.cfg.target_height_m]))

        def rms(e: Any) -> float:
            e = np.asarray(e).reshape(-1, 3)
            return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))) if e.size else math.nan

        return {"model": self.cfg.platform_model, "fixes": len(self.beacon.delivered),
                "estimate_rms_m": rms(post),
                "estimate_horizontal_rms_m": rms(np.c_[np.asarray(post).reshape(-1, 3)[:, :2],
                                                       np.zeros(len(post))]),
                "ahead_50ms_rms_m": rms(ahead),
                "now_rms_m": rms(now_err),
                "now_horizontal_rms_m": rms(np.c_[now_err[:, :2], np.zeros(len(now_err))])}


def make_beacon_predictor(model: str, b: BeaconConfig, turn_prior_tau_s: float | None = None
                          ) -> TurnPredictor | RoutePredictor | ConstantVelocityPredictor:
    """The platform estimator for beacon fixes with the beacon's noise."""
    if model in ("turn", "route"):
        turn = TurnPredictor(TurnFilterConfig(pos_sigma_m=max(b.sigma_h_m, 1e-3),
                                              vel_sigma_mps=max(b.sigma_vel_mps, 1e-3),
                                              vertical_sigma_m=max(b.sigma_v_m, 1e-3),
                                              turn_prior_tau_s=turn_prior_tau_s))
        return turn if model == "turn" else RoutePredictor(turn)
    if model == "cv":
        return ConstantVelocityPredictor(max(b.sigma_h_m, 1e-3), max(b.sigma_vel_mps, 1e-3),
                                         vertical_sigma_m=max(b.sigma_v_m, 1e-3))
    raise ValueError(f"unknown platform model {model!r} (route | turn | cv)")


def write_trace_csv(a: dict[str, np.ndarray], path: Path, metrics: dict[str, Any]) -> Path:
    """One row per tick (SI units, world ENU), plus ``<file>.meta.json`` with the metrics."""
    import csv
    import json

    path.parent.mkdir(parents=True, exist_ok=True)
    columns: list[tuple[str, np.ndarray]] = [("t_s", a["t"])]
    for key, unit, names in (("pos", "m", "xyz"), ("vel", "mps", "xyz"),
                             ("euler", "rad", ("roll", "pitch", "yaw")),
                             ("target_pos", "m", "xyz"), ("target_vel", "mps", "xyz"),
                             ("est_pos", "m", "xyz"), ("u", "", ("m1", "m2", "m3", "m4")),
                             ("du", "", ("m1", "m2", "m3", "m4"))):
        for i, n in enumerate(names):
            columns.append((f"{key}_{n}{'_' + unit if unit else ''}", a[key][:, i]))
    columns += [("solve_ms", a["solve_ms"]), ("compute_ms", a["compute_ms"]),
                ("iterations", a["iterations"])]
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow([c[0] for c in columns] + ["applied"])
        for k in range(len(a["t"])):
            w.writerow([f"{c[1][k]:.9g}" for c in columns] + [a["applied"][k]])
    meta = path.with_suffix(path.suffix + ".meta.json")
    meta.write_text(json.dumps(metrics, indent=2), encoding="utf-8")
    return path
