"""The vehicle stage: telemetry -> the 12-state estimate at the time the next setpoint acts.

Telemetry describes the vehicle ``age`` ago and the setpoint computed now acts
``ahead = uplink delay + command delay + compute lead (+ the attitude loop's dead time)`` from
now. A new sample is filtered (the vehicle Kalman filter, when configured) and predicted to
``now + ahead``: through the setpoints in flight (:mod:`flightctl.estimation.pipeline`) under
attitude actuation, through the motor commands in flight and their torques
(:mod:`flightctl.estimation.motor_pipeline`) under motor actuation when
``motor_latency_compensation`` is on, else with the last motor command's thrust,

    p += v dt + a dt^2 / 2,   v += a dt,   a = R e3 T / m - g e3,   angles += rates dt.

Without a new sample the last estimate is carried on to the next tick's acting time. The stage
also tracks how long the telemetry has been bit-identical (a stuck estimator) and hands every
new sample to the thrust-scale estimate while the vehicle is clear of any surface.
"""

from __future__ import annotations

import math

import numpy as np

from flightctl.estimation.motor_pipeline import MotorPipeline
from flightctl.estimation.pipeline import SetpointPipeline
from flightctl.estimation.thrust_scale import ThrustScaleEstimator
from flightctl.estimation.vehicle_kf import VehicleKalmanFilter
from flightctl.flightconfig import FlightConfig
from flightctl.mission import Phase
from flightctl.model.dynamics import thrust_axis
from flightctl.types import VehicleObservation
from flightctl.vehicle import Vehicle

THRUST_LEARNING_PHASES = frozenset({Phase.TAKEOFF, Phase.APPROACH, Phase.ABORT})
"""Where the thrust scale is learnt: in the air at the hover height, never near a surface."""
THRUST_LEARNING_MIN_HEIGHT_M = 0.15
"""...and at least this high above the floor (the floor holds a_z at 0 under the feet)."""
ON_FLOOR_HEIGHT_M, ON_FLOOR_CLIMB_MPS = 0.02, 0.05
"""Taking off but below this height and climbing slower: still resting on the floor."""


class VehicleStage:
    """The estimate of the module docstring; ``ahead`` and ``uplink_s`` are the last sample's."""

    def __init__(self, vehicle: Vehicle, cfg: FlightConfig, ts: float,
                 pipeline: SetpointPipeline | None, thrust_scale: ThrustScaleEstimator | None,
                 motor_pipeline: MotorPipeline | None = None) -> None:
        self.vehicle, self.cfg, self.ts = vehicle, cfg, ts
        self.pipeline, self.thrust_scale = pipeline, thrust_scale
        self.motor_pipeline = motor_pipeline
        self.kf = (VehicleKalmanFilter(vehicle, ts, cfg.telemetry_sigma_m,
                                       cfg.telemetry_sigma_mps)
                   if cfg.telemetry_sigma_m > 0 else None)
        self.obs: VehicleObservation | None = None
        self._obs_seq = -1
        self._frozen_since: float | None = None
        self._last_values: tuple[float, ...] | None = None
        self._values_since = 0.0
        self.x_est: np.ndarray | None = None
        self.x_est_t = 0.0
        self.ahead = 0.0
        self.uplink_s = 0.0
        self.compute_lead_s = 0.0
        """Real time: the setpoint leaves a tick's compute time after the tick's clock reading
        (the runner sets the median of the last ticks'); lock-step ticks take no time: 0."""

    def update(self, obs: VehicleObservation | None, now: float, phase: Phase,
               u_applied: np.ndarray) -> tuple[np.ndarray | None, float, float]:
        """(estimate at now + ahead, telemetry age [s], frozen duration [s]) after ``obs``
        (the link's newest sample, possibly the one already seen)."""
        if obs is not None and obs.seq != self._obs_seq:
            self._new_sample(obs, now, phase, u_applied)
        elif self.x_est is not None:
            if self.pipeline is not None:
                self.x_est = self.pipeline.predict(self.x_est, self.x_est_t, now + self.ahead,
                                                   self.uplink_s, self.cfg.floor_z_m)
                self.x_est_t = max(self.x_est_t, now + self.ahead)
            elif self.motor_pipeline is not None:
                self.x_est = self.motor_pipeline.predict(
                    self.x_est, self.x_est_t, now + self.ahead, self.uplink_s, u_applied,
                    self.cfg.floor_z_m)
                self.x_est_t = max(self.x_est_t, now + self.ahead)
            else:
                self.x_est = self._propagate(self.x_est, self.ts, u_applied)
        age = now - self.obs.sample_t_s if self.obs is not None else math.inf
        frozen = now - self._frozen_since if self._frozen_since is not None else 0.0
        return self.x_est, age, frozen

    def _new_sample(self, obs: VehicleObservation, now: float, phase: Phase,
                    u_applied: np.ndarray) -> None:
        self.obs, self._obs_seq = obs, obs.seq
        values = tuple(obs.state.tolist())
        if values != self._last_values:
            self._last_values, self._frozen_since = values, None
            self._values_since = obs.sample_t_s
        elif self._frozen_since is None:
            # Frozen since the first sample that carried these values, not since the repeat
            # arrived (a late repeat must not hide how long they have been frozen).
            self._frozen_since = min(now, self._values_since)
        if self.thrust_scale is not None:
            s = obs.state
            height = float(s[2]) - self.cfg.floor_z_m
            clear = phase in THRUST_LEARNING_PHASES and height > THRUST_LEARNING_MIN_HEIGHT_M
            stuck = phase is Phase.TAKEOFF and height < ON_FLOOR_HEIGHT_M \
                and float(s[5]) < ON_FLOOR_CLIMB_MPS
            self.thrust_scale.observe(obs.sample_t_s, float(s[5]), float(s[6]), float(s[7]),
                                      clear, stuck)
        if not obs.finite:
            return
        meas = obs.state
        x = self.kf.update(meas, u_applied) if self.kf is not None else meas.copy()
        ahead = obs.uplink_delay_s + self.cfg.command_delay_s + self.compute_lead_s
        if self.pipeline is not None:
            ahead += self.cfg.attitude_loop.dead_time_s
        self.ahead, self.uplink_s = ahead, obs.uplink_delay_s
        if self.pipeline is not None:
            self.x_est = self.pipeline.predict(x, obs.sample_t_s, now + ahead,
                                               obs.uplink_delay_s, self.cfg.floor_z_m)
        elif self.motor_pipeline is not None:
            self.x_est = self.motor_pipeline.predict(x, obs.sample_t_s, now + ahead,
                                                     obs.uplink_delay_s, u_applied,
                                                     self.cfg.floor_z_m)
        else:
            self.x_est = self._propagate(x, max(0.0, now - obs.sample_t_s) + ahead, u_applied)
        self.x_est_t = now + ahead

    def position_std(self) -> float:
        """1-sigma position uncertainty: the vehicle filter's when it runs, else telemetry's."""
        if self.obs is None:
            return math.inf
        if self.kf is not None:
            return float(math.sqrt(max(self.kf.position_variance)))
        return self.obs.position_std_m

    def _propagate(self, x: np.ndarray, dt: float, u_applied: np.ndarray) -> np.ndarray:
        """Predict the 12-state forward by ``dt`` with the last command's thrust (module
        docstring)."""
        if dt <= 0:
            return x
        v = self.vehicle
        thrust = float(np.sum(v.thrust_n(u_applied)))
        bx, by, bz = thrust_axis(float(x[6]), float(x[7]), float(x[8]))
        k = thrust / v.mass_kg
        acc = np.array([bx * k, by * k, bz * k - v.gravity_mps2])
        out = x.copy()
        out[0:3] += x[3:6] * dt + 0.5 * acc * dt * dt
        out[3:6] += acc * dt
        out[6:9] += x[9:12] * dt
        return out
