"""Nonlinear rigid-body dynamics of the quadrotor, with the seed paper's errata corrected.

With R = Rz(psi) Ry(theta) Rx(phi) (erratum 1: the ZYX matrix), f_i = k1 u_i^2 + k2 u_i + k3
and T = sum f_i:

    p_dot   = v
    v_dot   = R [0 0 T]^T / m - [0 0 g]^T                               (erratum 2)
    eta_dot = W(phi, theta) omega,   W = [[1, s_phi t_theta, c_phi t_theta],
                                          [0, c_phi,         -s_phi       ],
                                          [0, s_phi / c_theta, c_phi / c_theta]]
    omega_dot = I^-1 (tau - omega x I omega), i.e. p_dot = (tau_x + (Iyy - Izz) q r) / Ixx
                                               and cyclic                  (erratum 5)

Torques from motor positions (x_i, y_i) in the body frame and spin signs s_i:
    tau_x = sum y_i f_i = d (f3 + f4 - f1 - f2)
    tau_y = -sum x_i f_i = d (f2 + f3 - f1 - f4)                          (erratum 3)
    tau_z = sum s_i (q1 f_i + q2)                                         (erratum 4)
"""

from __future__ import annotations

import math

import numpy as np

from flightctl.model.layout import NX
from flightctl.vehicle import Vehicle


def rotation_zyx(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi): body FLU vectors to world ENU."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.array([
        [ct * cp, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
        [ct * sp, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
        [-st, ct * sf, ct * cf],
    ])


def thrust_axis(phi: float, theta: float, psi: float) -> tuple[float, float, float]:
    """R e3, the body z axis in world ENU (the third column of :func:`rotation_zyx`), in
    scalar arithmetic: the flight loop needs it every tick and np.cos on a scalar costs 1 us."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf


def euler_rate_matrix(phi: float, theta: float) -> np.ndarray:
    """W with eta_dot = W omega for ZYX Euler angles."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, tt = np.cos(theta), np.tan(theta)
    return np.array([
        [1.0, sf * tt, cf * tt],
        [0.0, cf, -sf],
        [0.0, sf / ct, cf / ct],
    ])


def motor_wrench(vehicle: Vehicle, u: np.ndarray) -> tuple[float, np.ndarray]:
    """Total thrust T [N] and body torque tau [N m] for motor commands u."""
    f = np.asarray(vehicle.thrust_n(np.asarray(u, dtype=float)))
    xy = vehicle.motor_xy
    tau = np.array([
        xy[:, 1] @ f,
        -(xy[:, 0] @ f),
        vehicle.yaw_sign @ (vehicle.q1_m * f + vehicle.q2_nm),
    ])
    return float(f.sum()), tau


def state_derivative(vehicle: Vehicle, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """dx/dt = f(x, u) for the 12-state model (see the module docstring)."""
    phi, theta, psi = x[6], x[7], x[8]
    omega = x[9:12]
    inertia = np.asarray(vehicle.inertia_kgm2)
    thrust, tau = motor_wrench(vehicle, u)
    dx = np.empty(NX)
    dx[0:3] = x[3:6]
    dx[3:6] = rotation_zyx(phi, theta, psi)[:, 2] * thrust / vehicle.mass_kg
    dx[5] -= vehicle.gravity_mps2
    dx[6:9] = euler_rate_matrix(phi, theta) @ omega
    dx[9:12] = (tau - np.cross(omega, inertia * omega)) / inertia
    return dx


def jacobians(vehicle: Vehicle, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Analytic A = df/dx (12x12) and B = df/du (12x4) at any (x, u).

    The thrust direction b = R e3 = [c_psi s_theta c_phi + s_psi s_phi,
    s_psi s_theta c_phi - c_psi s_phi, c_theta c_phi] gives dv_dot/d eta = (T/m) db/d eta and
    dv_dot/du_i = b f'(u_i)/m; the Euler kinematics and Euler's equations give the rest.
    """
    phi, theta, psi = x[6], x[7], x[8]
    p, q, r = x[9], x[10], x[11]
    ixx, iyy, izz = vehicle.inertia_kgm2
    u = np.asarray(u, dtype=float)
    thrust = float(np.sum(vehicle.thrust_n(u)))
    slope = np.asarray(vehicle.thrust_slope(u))
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st, tt = np.cos(theta), np.sin(theta), np.tan(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    m = vehicle.mass_kg

    A = np.zeros((NX, NX))
    A[0:3, 3:6] = np.eye(3)
    db_dphi = np.array([-cp * st * sf + sp * cf, -sp * st * sf - cp * cf, -ct * sf])
    db_dtheta = np.array([cp * ct * cf, sp * ct * cf, -st * cf])
    db_dpsi = np.array([-sp * st * cf + cp * sf, cp * st * cf + sp * sf, 0.0])
    A[3:6, 6] = db_dphi * thrust / m
    A[3:6, 7] = db_dtheta * thrust / m
    A[3:6, 8] = db_dpsi * thrust / m
    # eta_dot = W omega
    A[6, 6] = cf * tt * q - sf * tt * r
    A[6, 7] = (sf * q + cf * r) / ct ** 2
    A[7, 6] = -sf * q - cf * r
    A[8, 6] = (cf * q - sf * r) / ct
    A[8, 7] = (sf * q + cf * r) * st / ct ** 2
    A[6:9, 9:12] = euler_rate_matrix(phi, theta)
    # Euler's equations
    A[9, 10] = (iyy - izz) * r / ixx
    A[9, 11] = (iyy - izz) * q / ixx
    A[10, 9] = (izz - ixx) * r / iyy
    A[10, 11] = (izz - ixx) * p / iyy
    A[11, 9] = (ixx - iyy) * q / izz
    A[11, 10] = (ixx - iyy) * p / izz

    B = np.zeros((NX, 4))
    b = np.array([cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf])
    B[3:6, :] = np.outer(b, slope) / m
    xy = vehicle.motor_xy
    B[9, :] = xy[:, 1] * slope / ixx
    B[10, :] = -xy[:, 0] * slope / iyy
    B[11, :] = vehicle.yaw_sign * vehicle.q1_m * slope / izz
    return A, B
