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
landing, and STOP, turn the motors off.

Uploaded trajectories (pptraj.c, planner.c): DEFINE_TRAJECTORY names a run of pieces in the
trajectory memory (:mod:`sim.crazyflie.memory`), each piece 33 floats (x, y, z, yaw
coefficients c_0..c_7, duration T_k); START_TRAJECTORY flies them from now with time scale s
(the pieces last s T_k, p_s(t) = p(t / s)), reversed (p(T - t)), and shifted so that they
start at the last setpoint (relative position) and rotated about z by the shortest angle
from their start yaw to the current one (relative yaw: p = R_z p_raw + shift, the shift taken
before the rotation, as planner.c does; a reversed run ignores the rotation, as pptraj.c
does); past the end the last point is held.
Compressed trajectories and spirals are counted by name in ``unsupported``, as are starts of
an undefined trajectory (the firmware ignores those).
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from sim.crazyflie.commander import STOP, Mode, Setpoint

SET_GROUP_MASK, TAKEOFF, LAND, STOP_CMD, GO_TO, START_TRAJECTORY = 0, 1, 2, 3, 4, 5
DEFINE_TRAJECTORY, TAKEOFF_2, LAND_2, SPIRAL, GO_TO_2, START_TRAJECTORY_2 = 6, 7, 8, 11, 12, 13
UNSUPPORTED = {SPIRAL: "spiral"}
ALL_GROUPS = 0
LOW_LEVEL_PRIORITY_MS = 500
NUM_TRAJECTORY_DEFINITIONS = 31
LOCATION_MEM, TYPE_POLY4D, TYPE_POLY4D_COMPRESSED = 1, 0, 1
PIECE_FLOATS = 33
PIECE_BYTES = 4 * PIECE_FLOATS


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


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class Trajectory:
    """An uploaded piecewise trajectory in flight (the module docstring's evaluation)."""
    t0_s: float
    pieces: np.ndarray        # (n, 4, 8) coefficients
    durations: np.ndarray     # (n,) [s], before time scaling
    timescale: float
    reversed: bool = False
    shift: np.ndarray = field(default_factory=lambda: np.zeros(3))
    shift_yaw: float = 0.0
    landing: bool = False

    @property
    def duration_s(self) -> float:
        return float(self.durations.sum()) * self.timescale

    def _raw(self, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The unshifted pieces at ``tau`` in [0, duration] (scaled time)."""
        s = self.timescale
        last = len(self.durations) - 1
        for k, (coeffs, dur) in enumerate(zip(self.pieces, self.durations, strict=True)):
            if tau <= dur * s or k == last:
                u = min(tau, dur * s) / s
                powers = u ** np.arange(8)
                dpow = np.array([k * u ** (k - 1) if k else 0.0 for k in range(8)])
                ddpow = np.array([k * (k - 1) * u ** (k - 2) if k > 1 else 0.0
                                  for k in range(8)])
                return coeffs @ powers, coeffs @ dpow / s, coeffs @ ddpow / s ** 2
            tau -= dur * s
        raise AssertionError("unreachable")

    def evaluate(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        total = self.duration_s
        tau = t_s - self.t0_s
        ended = tau >= total
        tau = min(max(tau, 0.0), total)
        if self.reversed:
            p, v, a = self._raw(total - tau)
            v = -v
            p = p.copy()
            p[:3] += self.shift
        else:
            p, v, a = self._raw(tau)
            c, s_ = math.cos(self.shift_yaw), math.sin(self.shift_yaw)
            rot = np.array([[c, -s_], [s_, c]])
            p, v, a = p.copy(), v.copy(), a.copy()
            p[:2], v[:2], a[:2] = rot @ p[:2], rot @ v[:2], rot @ a[:2]
            p[3] += _wrap(self.shift_yaw)
            p[:3] += self.shift
        if ended:
            return p, np.zeros(4), np.zeros(4)
        return p, v, a

    def done(self, t_s: float) -> bool:
        return t_s - self.t0_s >= self.duration_s


class HighLevelCommander:
    """``handle`` takes each port-8 packet; ``setpoint(now)`` is the plan's setpoint while one
    runs (None when the high-level commander is idle)."""

    def __init__(self, trajectory_memory: bytearray | None = None) -> None:
        self.group_mask = ALL_GROUPS
        self.segment: Segment | Trajectory | None = None
        self.stopped = False          # STOP or a finished landing: motors off until a new plan
        self.unsupported: Counter[str] = Counter()
        self.commands: Counter[str] = Counter()
        self.memory = trajectory_memory if trajectory_memory is not None else bytearray(4096)
        self.definitions: dict[int, tuple[int, int, int, int]] = {}
        """trajectory id -> (location, type, offset, number of pieces)"""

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
        if cmd == DEFINE_TRAJECTORY:
            traj_id, location, kind, offset, n_pieces = struct.unpack("<BBBIB", data[1:])
            if traj_id < NUM_TRAJECTORY_DEFINITIONS:
                self.definitions[traj_id] = (location, kind, offset, n_pieces)
                self.commands["define_trajectory"] += 1
            else:
                self.unsupported["define_trajectory_id_out_of_range"] += 1
            return
        if cmd in (START_TRAJECTORY, START_TRAJECTORY_2):
            if cmd == START_TRAJECTORY:
                mask, relative, reverse, traj_id, timescale = struct.unpack("<BBBBf", data[1:])
                relative_yaw = 0
            else:
                mask, relative, relative_yaw, reverse, traj_id, timescale = struct.unpack(
                    "<BBBBBf", data[1:])
            if self._mine(mask):
                self._start_trajectory(now_s, pos, yaw, traj_id, timescale, bool(relative),
                                       bool(relative_yaw), bool(reverse))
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

    def _start_trajectory(self, now_s: float, pos: tuple[float, float, float], yaw: float,
                          traj_id: int, timescale: float, relative: bool, relative_yaw: bool,
                          reverse: bool) -> None:
        definition = self.definitions.get(traj_id)
        if definition is None:
            self.unsupported["start_undefined_trajectory"] += 1
            return
        location, kind, offset, n_pieces = definition
        if location != LOCATION_MEM or kind != TYPE_POLY4D:
            self.unsupported["start_trajectory_compressed" if kind == TYPE_POLY4D_COMPRESSED
                             else "start_trajectory_unknown_kind"] += 1
            return
        end = offset + n_pieces * PIECE_BYTES
        if n_pieces == 0 or end > len(self.memory) or not (math.isfinite(timescale)
                                                            and timescale > 0.0):
            raise ValueError("a trajectory past the trajectory memory, empty, or with a "
                             "non-positive time scale")
        floats = np.frombuffer(bytes(self.memory[offset:end]), dtype="<f4").astype(float)
        floats = floats.reshape(n_pieces, PIECE_FLOATS)
        if not np.all(np.isfinite(floats)) or np.any(floats[:, 32] <= 0.0):
            raise ValueError("a trajectory piece with a non-finite coefficient or no duration")
        traj = Trajectory(now_s, floats[:, :32].reshape(n_pieces, 4, 8), floats[:, 32],
                          timescale, reversed=reverse)
        if relative:
            start, _, _ = self._state(now_s, pos, yaw)
            first, _, _ = traj.evaluate(now_s)
            traj.shift = start[:3] - first[:3]
            if relative_yaw:   # as planner.c: the shift is taken before the rotation
                traj.shift_yaw = _wrap(_wrap(start[3]) - _wrap(first[3]))
        self.segment, self.stopped = traj, False
        self.commands["start_trajectory"] += 1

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
