"""A family of feasible platform motions: seeded random sequences of straights, turns either
way, stops, reversals and speed changes, as a ground vehicle (a rover, a car) drives them.

The deck moves as a unicycle with a jerk-limited speed and a rate-limited curvature,

    x' = v cos h,  y' = v sin h,  h' = v kappa,  v' = a,  a' = clip(k_a (a* - a), +-J),
    a* = clip(k_v (v* - v), -A_BRAKE, +A_DRIVE) (mirrored driving backwards),
    kappa' = clip((kappa* - kappa) / T_K, +-KAPPA_RATE),

driven segment by segment towards a target speed v* and curvature kappa*:

- ``straight``: kappa* = 0 for 1-3 s at the speed it has (or a new one, ``speed``);
- ``turn``: kappa* = +-1/R, R in [R_MIN, 2] m, through 30-180 deg, the speed lowered first so
  that v^2 / R stays within A_LAT;
- ``stop``: v* = 0 (braking at up to A_BRAKE = 0.6 g), a 0.5-1.5 s dwell;
- ``reverse``: stop, then backwards at 0.3-0.8 m/s for 1-2 s, then stop again;
- ``speed``: a new v* in [0.3, V_MAX].

Sampled every ``DT_S``; :class:`FamilyPath` interpolates position, velocity and acceleration
(world ENU, deck surface at z = 0) linearly between samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.paths import PathSample, PlatformPath

DT_S = 0.002
V_MAX = 1.2
A_DRIVE = 2.0
A_BRAKE = 0.6 * 9.81
A_LAT = 3.0
JERK = 8.0
R_MIN = 0.4
KAPPA_RATE = 4.0
K_V, K_A, T_K = 3.0, 25.0, 0.15
KINDS = ("straight", "turn", "stop", "reverse", "speed")


@dataclass(frozen=True)
class Segment:
    kind: str
    v_target: float
    kappa: float
    duration_s: float


class FamilyPath(PlatformPath):
    """One generated motion: samples of position, velocity and acceleration."""

    def __init__(self, name: str, t: np.ndarray, pos: np.ndarray, vel: np.ndarray,
                 acc: np.ndarray, segments: tuple[Segment, ...]) -> None:
        self.name, self.t, self.pos, self.vel, self.acc = name, t, pos, vel, acc
        self.segments = segments
        self.duration_s = float(t[-1])
        self.peak_acc_mps2 = float(np.max(np.linalg.norm(acc, axis=1)))

    def sample(self, t: float) -> PathSample:
        if t >= self.duration_s:
            return PathSample(self.pos[-1].copy(), self.vel[-1].copy(), self.acc[-1].copy())
        t = max(t, 0.0)
        i = min(int(t / DT_S), len(self.t) - 2)
        w = (t - self.t[i]) / DT_S
        def lerp(a: np.ndarray) -> np.ndarray:
            return (1 - w) * a[i] + w * a[i + 1]
        return PathSample(lerp(self.pos), lerp(self.vel), lerp(self.acc))


def _segments(rng: np.random.Generator, duration_s: float) -> list[Segment]:
    """Draw segments until they cover ``duration_s`` (module docstring)."""
    out: list[Segment] = [Segment("speed", float(rng.uniform(0.4, V_MAX)), 0.0, 2.0)]
    total, v = 2.0, out[0].v_target
    while total < duration_s:
        kind = str(rng.choice(KINDS, p=[0.25, 0.35, 0.15, 0.1, 0.15]))
        if kind == "straight":
            seg = Segment(kind, v, 0.0, float(rng.uniform(1.0, 3.0)))
        elif kind == "turn":
            radius = float(rng.uniform(R_MIN, 2.0))
            v = min(max(v, 0.3), math.sqrt(A_LAT * radius))
            angle = math.radians(float(rng.uniform(30.0, 180.0)))
            side = 1.0 if rng.random() < 0.5 else -1.0
            seg = Segment(kind, v, side / radius, angle * radius / v + 2 * T_K)
        elif kind == "stop":
            seg = Segment(kind, 0.0, 0.0, v / A_BRAKE * 2 + float(rng.uniform(0.5, 1.5)))
            v = 0.0
        elif kind == "reverse":
            back = -float(rng.uniform(0.3, 0.8))
            out.append(Segment("stop", 0.0, 0.0, v / A_BRAKE * 2 + 0.3))
            out.append(Segment(kind, back, 0.0, float(rng.uniform(1.0, 2.0))))
            seg = Segment("stop", 0.0, 0.0, 1.0)
            total += out[-1].duration_s + out[-2].duration_s
            v = 0.0
        else:
            v = float(rng.uniform(0.3, V_MAX))
            seg = Segment(kind, v, 0.0, float(rng.uniform(1.5, 3.0)))
        out.append(seg)
        total += seg.duration_s
    return out


def family_path(seed: int, duration_s: float = 20.0) -> FamilyPath:
    """The motion of ``seed`` over ``duration_s`` (module docstring)."""
    rng = np.random.default_rng(seed)
    segments = _segments(rng, duration_s)
    n = round(duration_s / DT_S) + 1
    t = np.arange(n) * DT_S
    pos, vel, acc = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    x = y = 0.0
    h = float(rng.uniform(-math.pi, math.pi))
    v = a = kappa = 0.0
    bounds = np.cumsum([s.duration_s for s in segments])
    j = 0
    for k in range(n):
        while j < len(segments) - 1 and t[k] >= bounds[j]:
            j += 1
        seg = segments[j]
        c, s_ = math.cos(h), math.sin(h)
        pos[k] = (x, y, 0.0)
        vel[k] = (v * c, v * s_, 0.0)
        lat = v * v * kappa
        acc[k] = (a * c - lat * s_, a * s_ + lat * c, 0.0)
        # Driving backwards the limits mirror: it speeds up at A_DRIVE and brakes at A_BRAKE.
        backwards = v < -1e-6 or (abs(v) <= 1e-6 and seg.v_target < 0)
        lo, hi = (-A_DRIVE, A_BRAKE) if backwards else (-A_BRAKE, A_DRIVE)
        a_star = min(max(K_V * (seg.v_target - v), lo), hi)
        a += min(max(K_A * (a_star - a), -JERK), JERK) * DT_S
        kappa += min(max((seg.kappa - kappa) / T_K, -KAPPA_RATE), KAPPA_RATE) * DT_S
        x += v * c * DT_S
        y += v * s_ * DT_S
        h += v * kappa * DT_S
        v += a * DT_S
    return FamilyPath(f"family-{seed}", t, pos, vel, acc, tuple(segments))
