"""Reference preview: the full state and feedforward command that track a predicted target path.

Given the target's predicted position p_k, velocity v_k and acceleration a_k (world ENU) at
k = 0..N, differential flatness of the quadrotor (yaw held at psi_r) gives:

    t_k     = a_k + g e3,            T_k = m |t_k|,        b_k = t_k / |t_k|
    phi_k   = -asin(b_y'),  theta_k = atan2(b_x', b_z')    with b' = Rz(-psi_r) b_k
    omega_k = W(phi_k, theta_k)^-1 d eta_k/dt               (central differences)
    tau_k   = I d omega_k/dt + omega_k x I omega_k
    f_k     = Alloc^-1 [T_k, tau_k]   and   u_ff,k = f^-1(f_k) per motor

where Alloc maps motor thrusts to [T, tau_x, tau_y, tau_z] for the vehicle's layout.
Two corrections for the real actuators: u_ff,k is taken at t_k + lead (the motors' first-order
lag, 15 ms: the command for the thrust wanted at t_k is the one wanted at t_k + tau), and each
motor's share around the collective (the torque part, from the attitude differentiated twice)
is bounded so the feedforward alone never saturates a motor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightctl.model.layout import NX
from flightctl.vehicle import Vehicle


@dataclass(frozen=True)
class TargetPreview:
    """The predicted target over the horizon, k = 0..N (N+1 rows), world ENU, SI.

    ``pos`` [m], ``vel`` [m/s], ``acc`` [m/s^2] of the point to track (deck centre plus the
    tracking height), and ``floor_z`` [m]: the height the vehicle must stay above at each k
    (the deck surface plus a clearance).
    """

    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    floor_z: np.ndarray

    @property
    def steps(self) -> int:
        return self.pos.shape[0] - 1


def flat_attitude(acc: np.ndarray, g: float, max_tilt_rad: float, yaw_rad: float = 0.0
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(phi, theta, |t|) of the thrust direction t = a + g e3 (tilt clipped to max_tilt):
    b = t / |t|, b' = Rz(-psi) b, phi = -asin(b'_y), theta = atan2(b'_x, b'_z)
    (= atan2(t'_x, t'_z): the scale cancels, so only b'_y is divided by |t|)."""
    t = np.array(acc, float)
    t[:, 2] = np.maximum(t[:, 2] + g, g * 0.2)
    horiz = np.hypot(t[:, 0], t[:, 1])
    # Clip the tilt: scale the horizontal part down to |t_xy| <= tan(max_tilt) t_z.
    scale = np.minimum(1.0, np.tan(max_tilt_rad) * t[:, 2] / np.maximum(horiz, 1e-12))
    tx, ty = t[:, 0] * scale, t[:, 1] * scale
    norm = np.hypot(horiz * scale, t[:, 2])
    if yaw_rad:
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        tx, ty = c * tx + s * ty, c * ty - s * tx
    return -np.arcsin(np.clip(ty / norm, -1.0, 1.0)), np.arctan2(tx, t[:, 2]), norm


def allocation_matrix(vehicle: Vehicle) -> np.ndarray:
    """Alloc (4x4): [T, tau_x, tau_y, tau_z - sum s_i q2] = Alloc f."""
    xy = vehicle.motor_xy
    return np.vstack([np.ones(4), xy[:, 1], -xy[:, 0], vehicle.yaw_sign * vehicle.q1_m])


class FeedforwardBuilder:
    """Turns a TargetPreview into the reference states x_r (N+1, 12) and commands u_ff (N+1, 4)."""

    def __init__(self, vehicle: Vehicle, ts: float, yaw_rad: float = 0.0,
                 max_tilt_rad: float = 0.7, lead_s: float = 0.0,
                 max_differential: float | None = None) -> None:
        self.vehicle = vehicle
        self.ts = ts
        self.yaw = yaw_rad
        self.max_tilt = max_tilt_rad
        self.lead_s = max(0.0, lead_s)
        self.max_differential = max_differential
        self._alloc_inv = np.linalg.inv(allocation_matrix(vehicle))
        self._q2_yaw = float(vehicle.yaw_sign.sum() * vehicle.q2_nm)
        self._inertia = np.asarray(vehicle.inertia_kgm2)

    def build(self, target: TargetPreview) -> tuple[np.ndarray, np.ndarray]:
        v = self.vehicle
        n = target.pos.shape[0]
        # Keep the thrust vector upright enough to be flyable: its tilt is clipped.
        phi, theta, norm = flat_attitude(target.acc, v.gravity_mps2, self.max_tilt, self.yaw)
        eta = np.column_stack([phi, theta, np.full(n, self.yaw)])
        eta_dot = np.gradient(eta, self.ts, axis=0) if n >= 3 else np.zeros_like(eta)
        # omega = W^-1 eta_dot with W^-1 = [[1, 0, -s_theta], [0, c_phi, s_phi c_theta],
        #                                  [0, -s_phi, c_phi c_theta]]
        cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
        omega = np.column_stack([
            eta_dot[:, 0] - st * eta_dot[:, 2],
            cf * eta_dot[:, 1] + sf * ct * eta_dot[:, 2],
            -sf * eta_dot[:, 1] + cf * ct * eta_dot[:, 2],
        ])
        omega_dot = np.gradient(omega, self.ts, axis=0) if n >= 3 else np.zeros_like(omega)
        tau = omega_dot * self._inertia + np.cross(omega, omega * self._inertia)
        wrench = np.column_stack([v.mass_kg * norm, tau[:, 0], tau[:, 1],
                                  tau[:, 2] - self._q2_yaw])
        f = wrench @ self._alloc_inv.T
        u_ff = self._lead(np.asarray(v.command_for_thrust(f)))
        if self.max_differential is not None:
            # The torque part comes from the attitude differentiated twice: bound each motor's
            # share around the collective so the feedforward never saturates the motors and
            # leaves the feedback its authority.
            mean = u_ff.mean(axis=1, keepdims=True)
            u_ff = mean + np.clip(u_ff - mean, -self.max_differential, self.max_differential)
        xr = np.zeros((n, NX))
        xr[:, 0:3] = target.pos
        xr[:, 3:6] = target.vel
        xr[:, 6:9] = eta
        xr[:, 9:12] = omega
        return xr, u_ff

    def _lead(self, u_ff: np.ndarray) -> np.ndarray:
        """u_ff,k taken from t_k + lead (linear interpolation, the last row held): the motors
        lag their command by their time constant, so the command that produces the thrust
        and torque wanted at t_k is the one wanted at t_k + tau (measured on the ellipse with
        the exact future: rms 1.4 -> 0.3 cm)."""
        if self.lead_s <= 0.0:
            return u_ff
        n = u_ff.shape[0]
        idx = np.minimum(np.arange(n) + self.lead_s / self.ts, n - 1.0)
        i0 = np.floor(idx).astype(int)
        i1 = np.minimum(i0 + 1, n - 1)
        frac = (idx - i0)[:, None]
        return u_ff[i0] * (1.0 - frac) + u_ff[i1] * frac


class PreviewSmoother:
    """Continuity of the platform preview across ticks (and across beacon fixes).

    Each tick the predictor gives the platform's position, velocity and acceleration at the
    absolute times t + k Ts, k = 0..N. Between fixes those predictions agree with the previous
    tick's for the same instants; a new fix (or noise) moves them, and fed raw that step
    becomes a step of the attitude reference and of the feedforward. Here each instant's value
    is blended from the previous tick's prediction of that same instant towards the new one,

        out_k = prev_{k+1} + blend (new_k - prev_{k+1})   (prev_{N+1} := 2 prev_N - prev_{N-1}),

    so a consistent predictor passes unchanged (no lag), and a jump at a fix is spread over
    about 1 / blend ticks while its far end, still raw, already shows it. The horizontal
    acceleration is then bounded to ``max_acc`` (the thrust tilt the feedforward may use:
    beyond it the deck cannot be followed and the feedforward would only saturate).
    """

    def __init__(self, blend: float = 1.0, max_acc_mps2: float | None = None) -> None:
        if not 0.0 < blend <= 1.0:
            raise ValueError(f"blend must be in (0, 1], got {blend}")
        self.blend = blend
        self.max_acc = max_acc_mps2
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        self._prev = None

    def __call__(self, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        out = []
        for i, new in enumerate((pos, vel, acc)):
            new = np.asarray(new, float)
            if self._prev is None or self._prev[i].shape != new.shape or self.blend >= 1.0:
                out.append(new.copy())
                continue
            old = self._prev[i]
            shifted = np.vstack([old[1:], 2.0 * old[-1:] - old[-2:-1]])  # end: extrapolated
            out.append(shifted + self.blend * (new - shifted))
        p, v, a = out
        if self.max_acc is not None:
            h = np.linalg.norm(a[:, :2], axis=1)
            a[:, :2] *= np.minimum(1.0, self.max_acc / np.maximum(h, 1e-12))[:, None]
        self._prev = (p, v, a)
        return p.copy(), v.copy(), a.copy()
