"""Rigid-body quadrotor plant integrated with RK4 at 1 kHz or faster.

State: position p and velocity v (world ENU), unit quaternion q = [w, x, y, z] rotating body
FLU vectors into the world, body rates w_b, and each motor's actual thrust f_i.

    p' = v
    v' = (q (x) [0, 0, sum f_i] (x) q^-1) / m - g e3 - R D R^T v / m      (D: body drag)
    q' = 1/2 q (x) [0, w_b]
    w_b' = J^-1 (sum r_i x [0, 0, f_i] + e3 sum s_i (q1 f_i + q2) - w_b x J w_b)
    f_i' = (f_cmd(u_i) - f_i) / tau_m                                    (motor lag)

with f_cmd(u) = k1 u^2 + k2 u + k3, r_i the motor positions, s_i the spin signs.
Ground contact: a flat floor (and any extra support surfaces) stop the fall. Resting on its
feet (thrust below weight) the body feels Coulomb friction against the surface point under it:
with N = m g - e3 . (R sum f_i e3 + F_ext) the normal force, the velocity relative to the
surface v_r changes by at most mu N h / m in a step h; a v_r that small sticks (v_r = 0),
a larger one slides, |v_r| reduced by that much. A deck accelerating harder than mu g
therefore carries a resting drone along only in part (mu = 0.8, a rubber foot: 7.8 m/s^2;
``friction_mu = inf`` holds it to the surface whatever the deck does).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from flightctl.vehicle import Vehicle


def quat_to_euler_zyx(q: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of a unit quaternion [w, x, y, z], ZYX convention."""
    w, x, y, z = q.tolist() if isinstance(q, np.ndarray) else (float(v) for v in q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


DEFAULT_FRICTION_MU = 0.8
"""Static and sliding friction coefficient of the feet on the deck and the floor (a rubber
foot on a painted deck)."""


@dataclass(frozen=True)
class Impact:
    """The first instant of a contact: velocity relative to the surface, attitude, time."""

    t_s: float
    surface: str
    pos: tuple[float, float, float]
    rel_vel: tuple[float, float, float]
    quat: tuple[float, float, float, float]


@dataclass
class PlantState:
    """Ground truth of the simulated vehicle (SI; world ENU, body FLU)."""

    pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    vel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    rates: np.ndarray = field(default_factory=lambda: np.zeros(3))
    thrusts: np.ndarray = field(default_factory=lambda: np.zeros(4))

    def copy(self) -> PlantState:
        return PlantState(self.pos.copy(), self.vel.copy(), self.quat.copy(),
                          self.rates.copy(), self.thrusts.copy())

    @property
    def euler(self) -> np.ndarray:
        return np.array(quat_to_euler_zyx(self.quat))


class QuadrotorPlant:
    """The nonlinear plant (see the module docstring), stepped by ``advance(u, dt)``."""

    def __init__(self, vehicle: Vehicle, dt_s: float = 0.001, state: PlantState | None = None,
                 floor_z_m: float | None = None, friction_mu: float = DEFAULT_FRICTION_MU
                 ) -> None:
        if not 0 < dt_s <= 0.001:
            raise ValueError(f"plant step must be in (0, 1 ms] for >= 1 kHz, got {dt_s} s")
        if not friction_mu >= 0:
            raise ValueError(f"friction_mu must be >= 0 (inf: no sliding), got {friction_mu}")
        self.friction_mu = float(friction_mu)
        self.vehicle = vehicle
        self.dt = dt_s
        self.state = state or PlantState()
        self.floor_z = floor_z_m
        self.mass = vehicle.mass_kg
        self.g = vehicle.gravity_mps2
        self.J = np.asarray(vehicle.inertia_kgm2, float)
        d = vehicle.arm_length_m / np.sqrt(2.0)
        # Motor positions written out from the X layout description (not from flightctl.model).
        self.r = np.array([[d, -d, 0.0], [-d, -d, 0.0], [-d, d, 0.0], [d, d, 0.0]])
        self._spin = [-1.0 if ccw else 1.0 for ccw in vehicle.spin_ccw]
        self.drag = np.asarray(vehicle.drag_n_s_per_m, float)
        self.tau_m = vehicle.motor_time_constant_s
        self._xy = [(float(a), float(b)) for a, b, _ in self.r]
        self._J = tuple(float(j) for j in self.J)
        self._drag = tuple(float(c) for c in self.drag)
        self._q1, self._q2 = vehicle.q1_m, vehicle.q2_nm
        self._ext: tuple[float, ...] = (0.0, 0.0, 0.0)
        self.time_s = 0.0
        self.external_force = np.zeros(3)
        self.contact = False
        # support(x, y) -> (top z, surface vx, vy, name) of a raised surface under (x, y), or
        # None; the floor is always there when floor_z is set.
        self.support: Callable[[float, float], tuple[float, float, float, str] | None] | None \
            = None
        self.contact_surface: str | None = None
        self.impact: Impact | None = None

    def commanded_thrust(self, u: np.ndarray) -> np.ndarray:
        v = self.vehicle
        u = np.clip(u, v.command_min, v.command_max)
        return v.k1_n * u ** 2 + v.k2_n * u + v.k3_n

    def hover_state(self, pos: np.ndarray) -> PlantState:
        """A state at rest at ``pos`` with motors spinning at hover thrust."""
        s = PlantState(pos=np.asarray(pos, float).copy())
        s.thrusts = np.full(4, self.mass * self.g / 4.0)
        return s

    def _deriv(self, y: list[float], f_cmd: list[float]) -> list[float]:
        """The right-hand side, in scalar arithmetic (small numpy arrays cost more than they
        save at this size)."""
        _, _, _, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, f1, f2, f3, f4 = y
        n = (qw * qw + qx * qx + qy * qy + qz * qz) ** 0.5
        qw, qx, qy, qz = qw / n, qx / n, qy / n, qz / n
        r00 = 1 - 2 * (qy * qy + qz * qz)
        r01 = 2 * (qx * qy - qw * qz)
        r02 = 2 * (qx * qz + qw * qy)
        r10 = 2 * (qx * qy + qw * qz)
        r11 = 1 - 2 * (qx * qx + qz * qz)
        r12 = 2 * (qy * qz - qw * qx)
        r20 = 2 * (qx * qz - qw * qy)
        r21 = 2 * (qy * qz + qw * qx)
        r22 = 1 - 2 * (qx * qx + qy * qy)
        total = f1 + f2 + f3 + f4
        # Drag in the body frame: F_b = -D (R^T v), F_w = R F_b.
        dx, dy, dz = self._drag
        bx = -dx * (r00 * vx + r10 * vy + r20 * vz)
        by = -dy * (r01 * vx + r11 * vy + r21 * vz)
        bz = -dz * (r02 * vx + r12 * vy + r22 * vz)
        ex, ey, ez = self._ext
        m = self.mass
        ax = (r02 * total + r00 * bx + r01 * by + r02 * bz + ex) / m
        ay = (r12 * total + r10 * bx + r11 * by + r12 * bz + ey) / m
        az = (r22 * total + r20 * bx + r21 * by + r22 * bz + ez) / m - self.g
        # Torque: sum r_i x (0, 0, f_i) = (y_i f_i, -x_i f_i, 0), plus the rotor reaction.
        (x1, y1), (x2, y2), (x3, y3), (x4, y4) = self._xy
        s1, s2, s3, s4 = self._spin
        q1, q2 = self._q1, self._q2
        tx = 0.0 + y1 * f1 + y2 * f2 + y3 * f3 + y4 * f4
        ty = 0.0 - x1 * f1 - x2 * f2 - x3 * f3 - x4 * f4
        tz = (0.0 + s1 * (q1 * f1 + q2) + s2 * (q1 * f2 + q2) + s3 * (q1 * f3 + q2)
              + s4 * (q1 * f4 + q2))
        jx, jy, jz = self._J
        dwx = (tx - (wy * jz * wz - wz * jy * wy)) / jx
        dwy = (ty - (wz * jx * wx - wx * jz * wz)) / jy
        dwz = (tz - (wx * jy * wy - wy * jx * wx)) / jz
        dqw = 0.5 * (-qx * wx - qy * wy - qz * wz)
        dqx = 0.5 * (qw * wx + qy * wz - qz * wy)
        dqy = 0.5 * (qw * wy - qx * wz + qz * wx)
        dqz = 0.5 * (qw * wz + qx * wy - qy * wx)
        if self.tau_m > 0:
            k = 1.0 / self.tau_m
            c1, c2, c3, c4 = f_cmd
            return [vx, vy, vz, ax, ay, az, dqw, dqx, dqy, dqz, dwx, dwy, dwz,
                    (c1 - f1) * k, (c2 - f2) * k, (c3 - f3) * k, (c4 - f4) * k]
        return [vx, vy, vz, ax, ay, az, dqw, dqx, dqy, dqz, dwx, dwy, dwz, 0.0, 0.0, 0.0, 0.0]

    def _pack(self) -> list[float]:
        s = self.state
        return [*s.pos.tolist(), *s.vel.tolist(), *s.quat.tolist(), *s.rates.tolist(),
                *s.thrusts.tolist()]

    def _unpack(self, y: list[float]) -> None:
        a = np.asarray(y, float)
        s = self.state
        s.pos, s.vel = a[0:3].copy(), a[3:6].copy()
        s.quat = a[6:10] / np.linalg.norm(a[6:10])
        s.rates, s.thrusts = a[10:13].copy(), a[13:17].copy()

    def advance(self, u: np.ndarray, duration_s: float) -> None:
        """Hold motor commands ``u`` for ``duration_s`` and integrate with RK4 substeps; the
        steady thrust of each motor is the vehicle file's f(u) = k1 u^2 + k2 u + k3."""
        veh = self.vehicle
        lo, hi = veh.command_min, veh.command_max
        c1, c2, c3 = veh.k1_n, veh.k2_n, veh.k3_n
        # commanded_thrust, per motor in scalar arithmetic (this runs at 1 kHz).
        self.advance_thrust([c1 * c * c + c2 * c + c3 for c in
                             (min(max(float(ui), lo), hi) for ui in np.asarray(u, float).tolist())],
                            duration_s)

    def advance_thrust(self, f_cmd: list[float], duration_s: float) -> None:
        """Hold the motors' steady thrusts ``f_cmd`` [N] (what a motor model upstream says its
        duty gives) for ``duration_s``; each motor's thrust follows through its lag tau_m."""
        self._ext = tuple(float(v) for v in self.external_force)
        n = max(1, round(duration_s / self.dt))
        h = duration_s / n
        y = self._pack()
        if self.tau_m <= 0:
            y[13:17] = f_cmd
        for _ in range(n):
            k1 = self._deriv(y, f_cmd)
            k2 = self._deriv([a + 0.5 * h * b for a, b in zip(y, k1, strict=True)], f_cmd)
            k3 = self._deriv([a + 0.5 * h * b for a, b in zip(y, k2, strict=True)], f_cmd)
            k4 = self._deriv([a + h * b for a, b in zip(y, k3, strict=True)], f_cmd)
            y = [a + (h / 6.0) * (b1 + 2 * b2 + 2 * b3 + b4)
                 for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4, strict=True)]
            y = self._ground(y, h)
            self.time_s += h
        self._unpack(y)

    def _friction(self, y: list[float], svx: float, svy: float, total_n: float,
                  h: float) -> None:
        """The module docstring's Coulomb friction on the horizontal velocity in ``y``."""
        if math.isinf(self.friction_mu):
            y[3], y[4] = svx, svy
            return
        qw, qx, qy, qz = y[6:10]
        n2 = qw * qw + qx * qx + qy * qy + qz * qz
        up = total_n * (1.0 - 2.0 * (qx * qx + qy * qy) / n2) + self._ext[2]
        normal = max(0.0, self.mass * self.g - up)
        rvx, rvy = y[3] - svx, y[4] - svy
        speed = math.hypot(rvx, rvy)
        dv = self.friction_mu * normal * h / self.mass
        if speed <= dv:
            y[3], y[4] = svx, svy
        else:
            keep = 1.0 - dv / speed
            y[3], y[4] = svx + keep * rvx, svy + keep * rvy

    def _ground(self, y: list[float], h: float | None = None) -> list[float]:
        """Contact with the floor or a raised support after a step of ``h`` [s] (default: the
        plant's): no penetration, no downward speed relative to the surface; resting on its
        feet, Coulomb friction (:meth:`_friction`); with more thrust than weight (lifting off)
        a strong drag towards the surface's velocity."""
        h = self.dt if h is None else h
        top, svx, svy, name = (self.floor_z, 0.0, 0.0, "floor") if self.floor_z is not None \
            else (-np.inf, 0.0, 0.0, "")
        if self.support is not None:
            raised = self.support(y[0], y[1])
            if raised is not None and raised[0] > top:
                top, svx, svy, name = raised
        if y[2] > top:
            self.contact = False
            self.contact_surface = None
            return y
        if not self.contact or self.contact_surface != name:
            self.impact = Impact(self.time_s + self.dt, name, (y[0], y[1], top),
                                 (y[3] - svx, y[4] - svy, y[5]), (y[6], y[7], y[8], y[9]))
        self.contact = True
        self.contact_surface = name
        y[2] = top
        if y[5] < 0:
            y[5] = 0.0
        total = sum(y[13:17])
        if total < self.mass * self.g:
            self._friction(y, svx, svy, total, h)
            y[10] *= 0.9
            y[11] *= 0.9
            y[12] *= 0.9
        else:
            y[3] = svx + 0.9 * (y[3] - svx)
            y[4] = svy + 0.9 * (y[4] - svy)
        return y
