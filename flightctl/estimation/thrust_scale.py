"""Online estimate of the thrust scale: how much of the commanded collective thrust the
vehicle really turns into vertical acceleration.

With T the collective thrust sent [N], m the vehicle file's mass and (phi, theta) the attitude,

    a_z + g = s T cos(phi) cos(theta) / m

s lumps a mass error (s = m_file / m_true: a positioning deck the file does not know), a
thrust-map error and a weak battery. The station sends T / s_hat for the thrust it wants, so a
wrong mass or thrust map leaves no steady height error (offset-free vertical control), and the
touchdown thrust cap, a fraction of the hover thrust, scales with it.

A scalar Kalman filter on s (random walk, q per second), measured between consecutive
telemetry samples: z = (v_z,k - v_z,k-1) / dt + g with H = mean(T c / m) over the same
interval, shifted by the uplink delay (the thrust that acted then). It learns only while the
vehicle is clear of any surface and the thrust is not saturated (a floor or a deck under the
feet holds a_z at 0 whatever the thrust).

A vehicle too weak for its file never leaves the floor to be measured. While it takes off and
still rests on the floor with more than hover thrust asked, the floor bounds s from above:
s T c / m < g, so s_hat is lowered towards that bound, at most ``liftoff_ramp_per_s`` of
itself per second, until it lifts off.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class ThrustScaleConfig:
    prior_sigma: float = 0.2            # s starts at 1 +- this
    rate_sigma_per_sqrt_s: float = 0.02  # random walk of s
    accel_sigma_mps2: float = 3.0       # noise of a differenced-velocity acceleration
    bounds: tuple[float, float] = (0.6, 1.6)
    min_interval_s: float = 0.008       # telemetry samples closer than this are skipped
    liftoff_ramp_per_s: float = 0.4     # how fast s_hat may fall while stuck on the floor
    liftoff_margin: float = 1.05        # asked thrust / hover thrust that should have lifted


class ThrustScaleEstimator:
    """The filter of the module docstring."""

    def __init__(self, mass_kg: float, gravity_mps2: float, max_collective_n: float,
                 cfg: ThrustScaleConfig | None = None) -> None:
        self.cfg = cfg or ThrustScaleConfig()
        self.m, self.g, self.t_max = mass_kg, gravity_mps2, max_collective_n
        self.scale = 1.0
        self.var = self.cfg.prior_sigma ** 2
        self.updates = 0
        self._sent: deque[tuple[float, float]] = deque(maxlen=64)  # (t acting, T sent)
        self._last: tuple[float, float] | None = None              # (t, v_z)

    def sent(self, t_acting_s: float, thrust_n: float) -> None:
        """A collective thrust that acts on the vehicle from ``t_acting_s`` on."""
        self._sent.append((t_acting_s, thrust_n))

    def correct(self, thrust_n: float) -> float:
        """The thrust to send for an effective ``thrust_n``: T / s_hat, within the range."""
        return min(max(0.0, thrust_n / self.scale), self.t_max)

    def _mean_thrust(self, t0: float, t1: float) -> float | None:
        """Time-average of the sent thrust over [t0, t1] (None: not all of it is known)."""
        if not self._sent or self._sent[0][0] > t0 or t1 <= t0:
            return None
        total, items = 0.0, list(self._sent)
        for i, (ta, thrust) in enumerate(items):
            tb = items[i + 1][0] if i + 1 < len(items) else math.inf
            lo, hi = max(ta, t0), min(tb, t1)
            if hi > lo:
                if thrust >= 0.95 * self.t_max:
                    return None          # saturated: the vehicle did not get what was asked
                total += thrust * (hi - lo)
        return total / (t1 - t0)

    def observe(self, t_s: float, vz_mps: float, roll_rad: float, pitch_rad: float,
                clear_of_surfaces: bool, stuck_on_floor: bool = False) -> None:
        """A telemetry sample (time it describes, vertical velocity, attitude);
        ``stuck_on_floor``: taking off but still resting on the floor."""
        last, self._last = self._last, (t_s, vz_mps)
        if not (clear_of_surfaces or stuck_on_floor) or last is None \
                or not math.isfinite(vz_mps):
            return
        dt = t_s - last[0]
        if dt < self.cfg.min_interval_s or dt > 0.1:
            return
        thrust = self._mean_thrust(last[0], t_s)
        if thrust is None:
            return
        h = thrust * math.cos(roll_rad) * math.cos(pitch_rad) / self.m
        if stuck_on_floor:
            if h * self.scale > self.cfg.liftoff_margin * self.g:
                bound = self.g / h
                floor = self.scale * (1.0 - self.cfg.liftoff_ramp_per_s * dt)
                self.scale = max(self.cfg.bounds[0], min(self.scale, max(bound, floor)))
            return
        if h <= 0.2 * self.g:
            return
        z = (vz_mps - last[1]) / dt + self.g
        c = self.cfg
        self.var += c.rate_sigma_per_sqrt_s ** 2 * dt
        gain = self.var * h / (h * h * self.var + c.accel_sigma_mps2 ** 2)
        self.scale = min(max(self.scale + gain * (z - h * self.scale), c.bounds[0]),
                         c.bounds[1])
        self.var *= 1.0 - gain * h
        self.updates += 1
