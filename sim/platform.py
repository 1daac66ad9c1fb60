"""The moving landing platform: a 10 cm x 20 cm deck carried along a path, heading along its
velocity. The deck frame has x along the heading (the 20 cm side) and y to the left."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.paths import PlatformPath


@dataclass(frozen=True)
class DeckGeometry:
    length_m: float = 0.20   # along the heading
    width_m: float = 0.10
    height_m: float = 0.10   # deck surface above the path (the floor is at path z)

    def __post_init__(self) -> None:
        for name in ("length_m", "width_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"deck {name} must be positive")
        if self.height_m < 0:
            raise ValueError("deck height_m must be >= 0")


@dataclass(frozen=True)
class DeckPose:
    t_s: float
    pos: tuple[float, float, float]     # deck surface centre, world ENU [m]
    vel: tuple[float, float, float]     # [m/s]
    heading_rad: float
    turn_rate_rads: float = 0.0         # heading rate, counter-clockwise positive

    def surface_velocity(self, x: float, y: float) -> tuple[float, float]:
        """Velocity of the deck point under (x, y): v_c + w e3 x (p - c) (a rigid deck)."""
        w = self.turn_rate_rads
        return (self.vel[0] - w * (y - self.pos[1]), self.vel[1] + w * (x - self.pos[0]))

    def to_deck(self, x: float, y: float) -> tuple[float, float]:
        """World (x, y) -> deck-frame (dx, dy): dx = R(-heading) (p - centre)."""
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        ex, ey = x - self.pos[0], y - self.pos[1]
        return c * ex + s * ey, -s * ex + c * ey


class MovingPlatform:
    """Samples the path after a start delay, easing in over ``ramp_s`` like a vehicle pulling
    away: path time tau(t) = t^2 / (2 T) for t < T, then t - T / 2 (so speed ramps linearly
    from 0 and the acceleration stays finite)."""

    def __init__(self, path: PlatformPath, geometry: DeckGeometry, start_s: float = 0.0,
                 ramp_s: float = 1.0) -> None:
        self.path, self.geometry, self.start_s, self.ramp_s = path, geometry, start_s, ramp_s
        self._heading = self._initial_heading()

    def _warp(self, t: float) -> tuple[float, float]:
        """(tau, dtau/dt) for time ``t`` since the start."""
        if t <= 0:
            return 0.0, 0.0
        T = self.ramp_s
        if T > 0 and t < T:
            return t * t / (2 * T), t / T
        return t - T / 2 if T > 0 else t, 1.0

    def _initial_heading(self) -> float:
        for t in (0.0, 0.05, 0.5):
            v = self.path.sample(t).vel
            if math.hypot(v[0], v[1]) > 1e-6:
                return math.atan2(v[1], v[0])
        return 0.0

    def pose(self, t_s: float) -> DeckPose:
        tau, rate = self._warp(t_s - self.start_s)
        sample = self.path.sample(tau)
        vel = sample.vel * rate
        speed2 = vel[0] ** 2 + vel[1] ** 2
        turn = 0.0
        if speed2 > 1e-6:
            self._heading = math.atan2(vel[1], vel[0])
            # w = (v x a) / |v|^2 along the path (the ease-in only scales the speed).
            a = sample.acc * rate * rate
            turn = float((vel[0] * a[1] - vel[1] * a[0]) / speed2)
        p = sample.pos
        return DeckPose(t_s, (float(p[0]), float(p[1]), float(p[2]) + self.geometry.height_m),
                        (float(vel[0]), float(vel[1]), float(vel[2])), self._heading, turn)

    def motion(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Deck surface centre [m] and velocity [m/s] at t (what the beacon measures)."""
        pose = self.pose(t_s)
        return np.asarray(pose.pos, float), np.asarray(pose.vel, float)

    def inside(self, pose: DeckPose, x: float, y: float, margin_m: float = 0.0) -> bool:
        dx, dy = pose.to_deck(x, y)
        g = self.geometry
        return abs(dx) <= g.length_m / 2 - margin_m and abs(dy) <= g.width_m / 2 - margin_m
