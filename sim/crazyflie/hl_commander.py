"""The firmware's high-level commander (crtp_commander_high_level.c and its planner), the part
cflib's ``HighLevelCommander`` and ``PositionHlCommander`` drive: take-off, land, go-to, stop,
on CRTP port 8. Each plan is the firmware's smooth segment: per axis (and yaw) the unique
7th-degree polynomial from the current position, velocity and acceleration (and zero jerk)
to the goal at rest (zero velocity, acceleration and jerk) in the given duration,

    p(t) = sum_k c_k t^k, k = 0..7:  p(0) = p0, p'(0) = v0, p''(0) = a0, p'''(0) = 0,
                                      p(T) = p1, p'(T) = p''(T) = p'''(T) = 0,

or, for a ``linear`` go-to, p0 + (p1 - p0) t / T. While a plan runs it is the setpoint (a
position setpoint with the plan's velocity) unless a low-level setpoint has come within
``LOW_LEVEL_PRIORITY_MS`` (the firmware's CRTP priority over the high-level one). A finished
landing, and STOP, turn the motors off. Uploaded trajectories (DEFINE / START_TRAJECTORY) and
spirals are not simulated: they are counted by name in ``unsupported`` and otherwise ignored,
as the firmware ignores a trajectory it has no definition of.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from dataclasses import dataclass

import numpy as np

from sim.crazyflie.commander import STOP, Mode, Setpoint

SET_GROUP_MASK, TAKEOFF, LAND, STOP_CMD, GO_TO, START_TRAJECTORY = 0, 1, 2, 3, 4, 5
DEFINE_TRAJECTORY, TAKEOFF_2, LAND_2, SPIRAL, GO_TO_2, START_TRAJECTORY_2 = 6, 7, 8, 11, 12, 13
UNSUPPORTED = {START_TRAJECTORY: "start_trajectory", DEFINE_TRAJECTORY: "define_trajectory",
               SPIRAL: "spiral", START_TRAJECTORY_2: "start_trajectory"}
ALL_GROUPS = 0
LOW_LEVEL_PRIORITY_MS = 500


def _poly7(p0: float, v0: float, a0: float, p1: float, duration: float) -> np.ndarray:
    """Coefficients c_0..c_7 of the module docstring's segment."""
    t = duration
    m = np.zeros((8, 8))
    b = np.array([p0, v0, a0, 0.0, p1, 0.0, 0.0, 0.0])
    for k in range(8):   # rows: p, p', p'', p''' at 0, then at T
        for d in range(4):
            if k >= d:
                coeff = math.factorial(k) / math.factorial(k - d)
                m[d, k] = coeff if k == d else 0.0
                m[4 + d, k] = coeff * t ** (k - d)
    return np.linalg.solve(m, b)


@dataclass
class Segment:
    t0_s: float
    duration_s: float
    coeffs: np.ndarray        # (4, 8): x, y, z, yaw; a row of NaN: linear from start to goal
    start: np.ndarray         # (4,)
    goal: np.ndarray          # (4,)
    linear: bool = False
    landing: bool = False

    def evaluate(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position + yaw, velocity + yaw rate, acceleration) at ``t_s``, held at the goal
        past the end."""
        tau = min(max(t_s - self.t0_s, 0.0), self.duration_s)
        if tau >= self.duration_s:
            return self.goal.copy(), np.zeros(4), np.zeros(4)
        if self.linear:
            rate = (self.goal - self.start) / self.duration_s
            return self.start + rate * tau, rate, np.zeros(4)
        powers = tau ** np.arange(8)
        dpow = np.array([k * tau ** (k - 1) if k else 0.0 for k in range(8)])
        ddpow = np.array([k * (k - 1) * tau ** (k - 2) if k > 1 else 0.0 for k in range(8)])
        return self.coeffs @ powers, self.coeffs @ dpow, self.coeffs @ ddpow

    def done(self, t_s: float) -> bool:
        return t_s - self.t0_s >= self.duration_s


class HighLevelCommander:
    """``handle`` takes each port-8 packet; ``setpoint(now)`` is the plan's setpoint while one
    runs (None when the high-level commander is idle)."""

    def __init__(self) -> None:
        self.group_mask = ALL_GROUPS
        self.segment: Segment | None = None
        self.stopped = False          # STOP or a finished landing: motors off until a new plan
        self.unsupported: Counter[str] = Counter()
        self.commands: Counter[str] = Counter()

    @property
    def active(self) -> bool:
        return self.segment is not None or self.stopped

    def _mine(self, mask: int) -> bool:
        return mask == ALL_GROUPS or bool(mask & self.group_mask)

    def handle(self, data: bytes, now_s: float, pos: tuple[float, float, float],
               yaw: float) -> None:
        """One command; ``pos`` / ``yaw`` the estimate (where an idle commander starts
        from). A wrong size raises ``struct.error`` (counted malformed by the caller)."""
        cmd = data[0]
        if cmd in UNSUPPORTED:
            self.unsupported[UNSUPPORTED[cmd]] += 1
            return
        if cmd == SET_GROUP_MASK:
            (self.group_mask,) = struct.unpack("<B", data[1:])
            self.commands["set_group_mask"] += 1
            return
        if cmd == STOP_CMD:
            (mask,) = struct.unpack("<B", data[1:])
            if self._mine(mask):
                self.segment, self.stopped = None, True
                self.commands["stop"] += 1
            return
        if cmd in (TAKEOFF_2, LAND_2):
            mask, height, goal_yaw, use_current, duration = struct.unpack("<Bff?f", data[1:])
            landing = cmd == LAND_2
        elif cmd in (TAKEOFF, LAND):
            mask, height, duration = struct.unpack("<Bff", data[1:])
            goal_yaw, use_current, landing = 0.0, True, cmd == LAND
        elif cmd in (GO_TO, GO_TO_2):
            if cmd == GO_TO:
                mask, relative, x, y, z, goal_yaw, duration = struct.unpack("<BBfffff", data[1:])
                linear = False
            else:
                mask, relative, linear_b, x, y, z, goal_yaw, duration = struct.unpack(
                    "<BBBfffff", data[1:])
                linear = bool(linear_b)
            if self._mine(mask):
                start, vel, acc = self._state(now_s, pos, yaw)
                goal = np.array([x, y, z, goal_yaw])
                if relative:
                    goal = goal + start
                self._plan(now_s, start, vel, acc, goal, duration, linear=linear)
                self.commands["go_to"] += 1
            return
        else:
            raise ValueError(f"unknown high-level command {cmd}")
        if self._mine(mask):
            start, vel, acc = self._state(now_s, pos, yaw)
            goal = start.copy()
            goal[2] = height
            goal[3] = start[3] if use_current else goal_yaw
            self._plan(now_s, start, vel, acc, goal, duration, landing=landing)
            self.commands["land" if landing else "takeoff"] += 1

    def _state(self, now_s: float, pos: tuple[float, float, float], yaw: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.segment is not None:
            return self.segment.evaluate(now_s)
        return np.array([*pos, yaw]), np.zeros(4), np.zeros(4)

    def _plan(self, now_s: float, start: np.ndarray, vel: np.ndarray, acc: np.ndarray,
              goal: np.ndarray, duration: float, linear: bool = False,
              landing: bool = False) -> None:
        if not (math.isfinite(duration) and duration > 0.0) or \
                not all(math.isfinite(v) for v in goal):
            raise ValueError("a high-level plan needs a positive duration and a finite goal")
        coeffs = np.zeros((4, 8)) if linear else np.array(
            [_poly7(float(start[i]), float(vel[i]), float(acc[i]), float(goal[i]), duration)
             for i in range(4)])
        self.segment = Segment(now_s, duration, coeffs, start, goal, linear, landing)
        self.stopped = False

    def setpoint(self, now_s: float) -> Setpoint | None:
        if self.segment is None:
            return STOP if self.stopped else None
        seg = self.segment
        if seg.landing and seg.done(now_s):
            self.segment, self.stopped = None, True
            return STOP
        p, v, _ = seg.evaluate(now_s)
        return Setpoint(Mode.POSITION, pos=(float(p[0]), float(p[1]), float(p[2])),
                        vel=(float(v[0]), float(v[1]), float(v[2])), yaw=float(p[3]))
