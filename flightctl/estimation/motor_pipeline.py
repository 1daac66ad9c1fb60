"""Latency compensation through the motor commands in flight (the motor-level path).

A motor command acts on the body through its torques at once: within the tens of ms between
a telemetry sample and the moment the next command acts, the commands already sent change the
body rates, and with them the attitude and the thrust direction. Holding the measured rates
(the last command's thrust along an attitude moved by the sampled rates) let a 3 ms link
tumble the vehicle. This module predicts the 12-state through the commands in flight with the
rigid-body model of :mod:`flightctl.model.dynamics`,

    x' = f(x, u(t - d)),   f: p' = v, v' = R e3 T(u) / m - g e3, eta' = W(eta) omega,
                              omega' = J^-1 (tau(u) - omega x J omega),

u(s) the command sent at s (held until the next), d the uplink delay, integrated with the
midpoint rule in steps of at most ``STEP_S``, in scalar arithmetic with each command's thrust
and torques computed once when it is recorded (``state_derivative`` on numpy's small arrays
cost 1.3 ms for a 20 ms prediction; this, 0.09 ms). Before the first command, and for a stop
(motors off), the given fallback command. The floor holds the vehicle up as in
:mod:`flightctl.estimation.pipeline`. A span longer than ``MAX_SPAN_S`` (stale telemetry) is
predicted over its last MAX_SPAN_S only: beyond the delays the loop compensates, a longer
integration costs a tick's budget and adds no information.
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from flightctl.model.dynamics import motor_wrench, thrust_axis
from flightctl.vehicle import Vehicle

Wrench = tuple[float, float, float, float]
"""(T [N], tau_x, tau_y, tau_z [N m]) of one command."""

STEP_S = 0.002
HISTORY_S = 1.0
MAX_SPAN_S = 0.25


class MotorPipeline:
    """The motor commands sent (loop clock) and the prediction through them."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.vehicle = vehicle
        self.m, self.g = vehicle.mass_kg, vehicle.gravity_mps2
        self.ixx, self.iyy, self.izz = (float(v) for v in vehicle.inertia_kgm2)
        self._times: list[float] = []
        self._wrenches: list[Wrench] = []

    def wrench(self, motors: np.ndarray) -> Wrench:
        thrust, tau = motor_wrench(self.vehicle, np.asarray(motors, float))
        return thrust, float(tau[0]), float(tau[1]), float(tau[2])

    def record(self, t_sent_s: float, motors: np.ndarray) -> None:
        """Normalised motor commands m1..m4 left at ``t_sent_s`` (zeros for a stop)."""
        if self._times and t_sent_s < self._times[-1]:
            t_sent_s = self._times[-1]
        self._times.append(t_sent_s)
        self._wrenches.append(self.wrench(motors))
        if self._times[0] < t_sent_s - HISTORY_S and len(self._times) > 1:
            keep = max(0, bisect.bisect_left(self._times, t_sent_s - HISTORY_S) - 1)
            del self._times[:keep], self._wrenches[:keep]

    def _acting(self, t_s: float, fallback: Wrench) -> Wrench:
        i = bisect.bisect_right(self._times, t_s) - 1
        return self._wrenches[i] if i >= 0 else fallback

    def _derivative(self, s: list[float], w: Wrench) -> list[float]:
        """f(x, u) of the module docstring on the 12 floats of ``s``."""
        phi, theta, psi, p, q, r = s[6], s[7], s[8], s[9], s[10], s[11]
        thrust, tx, ty, tz = w
        bx, by, bz = thrust_axis(phi, theta, psi)
        k = thrust / self.m
        cf, sf, ct, tt = math.cos(phi), math.sin(phi), math.cos(theta), math.tan(theta)
        ixx, iyy, izz = self.ixx, self.iyy, self.izz
        return [s[3], s[4], s[5], bx * k, by * k, bz * k - self.g,
                p + (sf * q + cf * r) * tt, cf * q - sf * r, (sf * q + cf * r) / ct,
                (tx + (iyy - izz) * q * r) / ixx, (ty + (izz - ixx) * r * p) / iyy,
                (tz + (ixx - iyy) * p * q) / izz]

    def predict(self, x: np.ndarray, t_from_s: float, t_to_s: float, uplink_s: float,
                fallback: np.ndarray, floor_z_m: float = -math.inf) -> np.ndarray:
        """The 12-state ``x`` (at ``t_from_s``) predicted to ``t_to_s`` [s, loop clock]."""
        t_from_s = max(t_from_s, t_to_s - MAX_SPAN_S)
        if t_to_s <= t_from_s:
            return x
        held = self.wrench(fallback)
        s = [float(v) for v in x]
        t = t_from_s
        while t < t_to_s - 1e-9:
            h = min(STEP_S, t_to_s - t)
            w = self._acting(t + 0.5 * h - uplink_s, held)
            k1 = self._derivative(s, w)
            k2 = self._derivative([a + 0.5 * h * b for a, b in zip(s, k1, strict=True)], w)
            nxt = [a + h * b for a, b in zip(s, k2, strict=True)]
            support = min(s[2], floor_z_m)
            if nxt[2] < support:
                nxt[2], nxt[5] = support, max(nxt[5], 0.0)
                nxt[9:12] = s[9:12]         # standing on it: no tumbling into the floor
            s = nxt
            t += h
        return np.array(s)
