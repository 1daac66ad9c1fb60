"""Latency compensation through the setpoints in flight.

Telemetry describes the vehicle some tens of ms ago, and the setpoint computed now acts some
tens of ms from now; in between, the vehicle is driven by setpoints already sent. This module
predicts the 12-state from a telemetry sample to the moment the next setpoint acts by
replaying those setpoints through the identified closed attitude loop (first order with dead
time, :class:`flightctl.control.attitude_mpc.AttitudeLoopModel`):

    phi'   = (k phi_c(t - d) - phi) / tau,  theta' = (k theta_c(t - d) - theta) / tau,
    psi'   = r (the measured yaw rate),
    v'     = R(phi, theta, psi) e3 T(t - d) / m - g e3,    p' = v,

with phi_c(s), theta_c(s), T(s) the roll, pitch and collective thrust of the setpoint sent
at s (held until the next), d = uplink delay + the loop's dead time, k its DC gain, world
ENU / body FLU.
Each step of at most ``STEP_S`` integrates the attitude exactly (phi += (phi_c - phi)
(1 - exp(-h / tau))), then v and p with the step's mean acceleration. Body rates pass
through. Before the first setpoint the attitude is held and T = m g. The floor (a height
given to :meth:`SetpointPipeline.predict`) holds the vehicle up: a step that would take it
below the floor ends on it with no downward speed, so a drone resting there under stop
setpoints (no thrust) is not predicted into a free fall through it.

Extrapolating the measured rates instead (angles += rates dt, the latest thrust for the whole
interval) missed the attitude at the setpoint's acting time by 4.1 deg rms (p99 11) on a SITL
ellipse at 10 ms latency and 2 % loss; replaying the setpoints, 1.6 deg (p99 4.0), and the
velocity 5.6 -> 2.0 cm/s rms (``tools/prediction_replay.py`` on that flight's log against the
world's ground truth). That ellipse batch went from 7/10 landings to 10/10.
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from flightctl.model.dynamics import thrust_axis

STEP_S = 0.005
HISTORY_S = 1.0
"""Setpoints older than this (beyond any delay the loop compensates) are forgotten."""
MAX_SPAN_S = 0.25
"""A longer prediction (telemetry that stale) covers its last MAX_SPAN_S only: a second of
setpoints costs four times as much (0.57 against 0.15 ms here, several ms on a loaded
machine), in the very ticks that already run late, for an estimate the safety rules distrust
anyway (they hold from 100 ms of silence)."""


class SetpointPipeline:
    """The setpoints sent (loop clock) and the prediction through them."""

    def __init__(self, tau_s: float, dead_time_s: float, mass_kg: float,
                 gravity_mps2: float, gain: float = 1.0) -> None:
        if tau_s <= 0 or dead_time_s < 0 or gain <= 0:
            raise ValueError(f"attitude loop tau and gain must be > 0 and dead time >= 0, got "
                             f"{tau_s}, {gain}, {dead_time_s}")
        self.tau_s, self.dead_time_s, self.gain = tau_s, dead_time_s, gain
        self.mass_kg, self.g = mass_kg, gravity_mps2
        self._times: list[float] = []
        self._setpoints: list[tuple[float | None, float | None, float]] = []
        self._step_decay = 1.0 - math.exp(-STEP_S / tau_s)

    def record(self, t_sent_s: float, roll_rad: float | None, pitch_rad: float | None,
               thrust_n: float) -> None:
        """A setpoint left at ``t_sent_s``; roll/pitch None for one without an attitude (a
        stop: the attitude is held)."""
        if self._times and t_sent_s < self._times[-1]:
            t_sent_s = self._times[-1]   # keep the history sorted whatever the clock did
        self._times.append(t_sent_s)
        self._setpoints.append((roll_rad, pitch_rad, thrust_n))
        if self._times[0] < t_sent_s - HISTORY_S and len(self._times) > 1:
            cut = bisect.bisect_left(self._times, t_sent_s - HISTORY_S)
            keep = max(0, cut - 1)   # the one acting at the window's start stays
            del self._times[:keep], self._setpoints[:keep]

    def _acting(self, t_s: float) -> tuple[float | None, float | None, float] | None:
        i = bisect.bisect_right(self._times, t_s) - 1
        return self._setpoints[i] if i >= 0 else None

    def predict(self, x: np.ndarray, t_from_s: float, t_to_s: float,
                uplink_s: float, floor_z_m: float = -math.inf) -> np.ndarray:
        """The 12-state ``x`` (at ``t_from_s``) predicted to ``t_to_s`` [s, loop clock],
        held up by the floor at ``floor_z_m`` (world ENU z) from below; at most the last
        MAX_SPAN_S of the interval."""
        t_from_s = max(t_from_s, t_to_s - MAX_SPAN_S)
        if t_to_s <= t_from_s:
            return x
        delay = uplink_s + self.dead_time_s
        px, py, pz, vx, vy, vz = (float(v) for v in x[0:6])
        phi, theta, psi, yaw_rate = float(x[6]), float(x[7]), float(x[8]), float(x[11])
        g, m = self.g, self.mass_kg
        t = t_from_s
        while t < t_to_s - 1e-9:
            h = min(STEP_S, t_to_s - t)
            decay = self._step_decay if h == STEP_S else 1.0 - math.exp(-h / self.tau_s)
            setpoint = self._acting(t + 0.5 * h - delay)
            thrust = m * g
            phi_end, theta_end = phi, theta
            if setpoint is not None:
                roll_c, pitch_c, thrust = setpoint
                if roll_c is not None and pitch_c is not None:
                    phi_end = phi + (self.gain * roll_c - phi) * decay
                    theta_end = theta + (self.gain * pitch_c - theta) * decay
            # The thrust direction R e3 at the step's mean attitude, world ENU.
            bx, by, bz = thrust_axis(0.5 * (phi + phi_end), 0.5 * (theta + theta_end), psi)
            k = thrust / m
            ax, ay, az = bx * k, by * k, bz * k - g
            phi, theta = phi_end, theta_end
            px += (vx + 0.5 * ax * h) * h
            py += (vy + 0.5 * ay * h) * h
            pz_next = pz + (vz + 0.5 * az * h) * h
            vx += ax * h
            vy += ay * h
            vz += az * h
            support = min(pz, floor_z_m)   # a sample a little below the floor stays there
            if pz_next < support:
                pz_next, vz = support, max(vz, 0.0)
            pz = pz_next
            psi += yaw_rate * h
            t += h
        out = np.array(x, float, copy=True)
        out[0:9] = (px, py, pz, vx, vy, vz, phi, theta, psi)
        return out
