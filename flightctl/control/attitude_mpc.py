"""Delta-u MPC on the closed onboard attitude loop (the ``attitude`` plant model).

The real firmware has no motor port, so over the radio the MPC commands roll, pitch, yaw rate
and collective thrust, and the onboard PID tracks them. Its plant is then the closed attitude
loop, identified on the SITL as first order with time constant tau (plus a dead time the
flight loop predicts across):

    p' = v,   vx' = g theta,   vy' = -g phi,   vz' = a_z,
    phi' = (phi_c - phi) / tau,   theta' = (theta_c - theta) / tau

(hover-linear, yaw held at 0, ZYX angles of body FLU in world ENU). State x_a = [p, v, phi,
theta] (8), input w = [phi_c, theta_c, a_z] (3). The reference comes from flatness of the
predicted target: phi_r, theta_r from the thrust direction of a + g e3, a_z,r = a_z, and the
feedforward command inverts the loop, w_ff = [phi_r + tau phi_r', theta_r + tau theta_r',
a_z,r]. As in the motor-level error-state MPC, the QP is in du over the augmented state
Z = [x_a - x_r ; w_prev - w_ff,prev] with a DARE terminal cost, hard |du| and command ranges,
and a soft floor row. Collective thrust sent: T = m (g + a_z) / (cos phi_c cos theta_c).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from flightctl.control.condensed import CondensedQP, QpSolution, SolverSettings, StateRows
from flightctl.control.config import default_move_blocks
from flightctl.control.mpc import Applied, MpcResult, PlannedPath, _lqr
from flightctl.control.reference import TargetPreview, flat_attitude
from flightctl.vehicle import Vehicle

NXA, NW = 8, 3
POS, VEL = slice(0, 3), slice(3, 6)
IZ = 2


@dataclass(frozen=True)
class AttitudeLoopModel:
    """The identified closed attitude loop (``tools/identify_attitude.py`` on the SITL, whose
    controller matches the firmware's own code step by step, see docs/firmware.md): a roll
    step of 10 deg at hover, the estimate fitted with a first order plus dead time. The real
    firmware's controller in the same world gives the same fit (tau 0.1257 s, 27.7 ms)."""

    tau_s: float = 0.126
    """Time constant of the closed onboard attitude loop the MPC plans with."""
    # Predicting 45 ms ahead tracked the ellipse best in a firmware lock-step sweep (the loop
    # has more phase lag than a first order).
    dead_time_s: float = 0.045
    fit_dead_time_s: float = 0.028
    """The fit's own dead time: the setpoints already in flight are replayed with it
    (:mod:`flightctl.estimation.pipeline`)."""
    gain: float = 1.0
    """DC gain k: the loop settles at k times the angle sent. The station sends phi_c / k so
    the plan's unity-gain model holds (1.0 on the SITL and the real firmware's controller)."""
    source: str = "SITL roll step response at hover, first-order-plus-dead-time fit"
    """Where the model comes from (a flightctl identify file once one is loaded)."""


ATTITUDE_SOLVER = SolverSettings(adaptive_rho_interval=15, adaptive_rho_tolerance=2.0)
"""OSQP for the attitude MPC: rho re-estimated every 15 iterations (not 25) and moved when off by
2x (not 5x). The QP's best rho swings over 0.0004-0.035 within a flight and the adapted rho
carries over from one tick to the next: the ticks after a jump of the reference (APPROACH
entry, the last of DESCEND) ran 130-400 iterations on a rho left from the regime before.
Replaying 20 captured SITL flights (10 ms / 2 %): iterations p99 91 -> 65 (line) and 80 -> 55
(ellipse), solves of >= 200 iterations 3 -> 0, failures 1 -> 0; SITL A/B, 12 flights per arm
and path: solves of >= 100 iterations per flight 4.1 -> 0.8 (line) and 1.4 -> 0.7 (ellipse).
The price, in lock-step through the simulated firmware (30 landings a path): the ellipse's
TOUCHDOWN-entry solve (the reference's sink stops) takes 335-355 iterations instead of 100-160,
one tick a flight, while the line's solves of >= 100 iterations fell 27 -> 8."""


@dataclass(frozen=True)
class AttitudeMpcConfig:
    horizon: int = 30
    """Prediction horizon of the attitude MPC, in control steps."""
    ts_s: float = 0.01
    """Control period (the loop's tick)."""
    q_pos: float = 100.0
    """Weight on the position error (per m, each axis)."""
    q_vel: float = 6.0
    """Weight on the velocity error (per m/s, each axis)."""
    q_att: float = 1.0
    """Weight on the roll and pitch error against the flat reference (per rad)."""
    r_du: tuple[float, float, float] = (50.0, 50.0, 0.5)
    """Weights on each command's change per tick (roll, pitch [rad], a_z [m/s^2])."""
    du_max: tuple[float, float, float] = (0.08, 0.08, 2.0)
    """Bound on each command's change per tick (roll, pitch [rad], a_z [m/s^2])."""
    max_tilt_rad: float = 0.75
    """Bound on the commanded roll and pitch (and by the thrust available)."""
    a_z_range_mps2: tuple[float, float] = (-7.0, 9.0)
    """Range of the commanded vertical acceleration (top also by the thrust)."""
    max_position_error_m: float = 0.4
    """Position error the plan sees at most (a far target is approached)."""
    yaw_gain: float = 2.0
    """Yaw rate command = -k psi [1/s]."""
    floor_soft_weights: tuple[float, float] = (1e4, 1e2)
    """Linear and quadratic weights of the soft floor row."""
    fallback_after: int = 3
    """Failed solves in a row after which the controller holds level."""
    solver: SolverSettings = ATTITUDE_SOLVER


TORQUE_MARGIN = 0.85
"""The share of the firmware's most collective thrust the plan may use; the rest stays for
the attitude loop's differential thrust (a rotor at its cap cannot add torque)."""


def thrust_limits(vehicle: Vehicle, cfg: AttitudeMpcConfig) -> tuple[float, float]:
    """(tilt limit [rad], a_z upper bound [m/s^2]) within what the firmware can deliver:
    T_usable = margin x T_max, a_z <= T_usable / m - g, and a level hold at the tilt limit
    needs m g / cos(tilt) <= T_usable. Each is the tighter of this and the configured one."""
    usable = TORQUE_MARGIN * vehicle.max_collective_n
    a_z_hi = min(cfg.a_z_range_mps2[1], usable / vehicle.mass_kg - vehicle.gravity_mps2)
    ratio = vehicle.weight_n / usable
    tilt = min(cfg.max_tilt_rad, math.acos(min(1.0, ratio)))
    if a_z_hi <= 0.0 or tilt <= 0.05:
        raise ValueError(f"{vehicle.source}: the firmware's thrust "
                         f"({vehicle.max_collective_n:.3f} N) leaves no climb or tilt margin "
                         f"for {vehicle.mass_kg * 1000:.1f} g")
    return tilt, a_z_hi


def attitude_model(tau_s: float, g: float, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH discretisation (Ad, Bd) of the module docstring's model."""
    A = np.zeros((NXA, NXA))
    A[0:3, 3:6] = np.eye(3)
    A[3, 7] = g
    A[4, 6] = -g
    A[6, 6] = A[7, 7] = -1.0 / tau_s
    B = np.zeros((NXA, NW))
    B[5, 2] = 1.0
    B[6, 0] = B[7, 1] = 1.0 / tau_s
    M = np.zeros((NXA + NW, NXA + NW))
    M[:NXA, :NXA], M[:NXA, NXA:] = A, B
    E = expm(M * ts)
    return E[:NXA, :NXA], E[:NXA, NXA:]


class AttitudeMpc:
    """Same contract as :class:`flightctl.control.mpc.MpcController`: ``step(x, preview)`` with
    the 12-state estimate; ``u`` of the result is [phi_c, theta_c, a_z]."""

    def __init__(self, vehicle: Vehicle, loop: AttitudeLoopModel, cfg: AttitudeMpcConfig
                 ) -> None:
        self.vehicle, self.loop, self.cfg = vehicle, loop, cfg
        self.N = cfg.horizon
        self.g = vehicle.gravity_mps2
        Ad, Bd = attitude_model(loop.tau_s, self.g, cfg.ts_s)
        self.Ad, self.Bd = Ad, Bd
        nz = NXA + NW
        self.Aa = np.block([[Ad, Bd], [np.zeros((NW, NXA)), np.eye(NW)]])
        self.Ba = np.vstack([Bd, np.eye(NW)])
        q = np.r_[[cfg.q_pos] * 3, [cfg.q_vel] * 3, [cfg.q_att] * 2, [1e-6] * NW]
        self.Qa = np.diag(q)
        self.R = np.diag(cfg.r_du)
        P, self.K = _lqr(self.Aa, self.Ba, self.Qa, self.R)
        tilt, a_z_hi = thrust_limits(vehicle, cfg)
        self.u_min = np.array([-tilt, -tilt, cfg.a_z_range_mps2[0]])
        self.u_max = np.array([tilt, tilt, a_z_hi])
        self.du_max = np.asarray(cfg.du_max, float)
        rows = StateRows(S=np.eye(nz)[[IZ]], soft=(True,))
        self.qp = CondensedQP(self.Aa, self.Ba, self.Qa, P, self.R, self.N, self.du_max,
                              self.u_min, self.u_max, rows, cfg.floor_soft_weights, cfg.solver,
                              default_move_blocks(self.N))
        self.u_prev = np.zeros(NW)
        self.failures_in_row = 0
        self.failed_solves = 0
        self._attitudes: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        """(acc, phi_r, theta_r, w_ff) of the last two accelerations (:meth:`reference`)."""
        self._no_upper = np.full((self.N, 1), np.inf)
        self.predict_states = True
        """False: ``predicted_x`` rows 1..N are NaN, not computed (the flight loop sends the
        MPC's own first input and never reads the prediction: 3 % of its tick); the result's
        ``plan`` computes them when asked (the live view, on its own thread)."""

    def reset(self) -> None:
        self.u_prev = np.zeros(NW)

    def reference(self, target: TargetPreview) -> tuple[np.ndarray, np.ndarray]:
        """x_r (N+1, 8) and w_ff (N+1, 3) from the preview (module docstring). The attitude
        part depends on the preview's acceleration only: it is kept for the last two
        accelerations seen (:meth:`prepare_reference`'s and the last tick's: over a fixed
        target, TAKEOFF's, it is the same zeros every tick) and used while the acceleration
        equals one of them exactly."""
        n = target.pos.shape[0]
        phi, theta, w_ff = self._attitude_for(target.acc)
        xr = np.empty((n, NXA))
        xr[:, POS], xr[:, VEL] = target.pos, target.vel
        xr[:, 6], xr[:, 7] = phi, theta
        return xr, w_ff

    def prepare_reference(self, acc: np.ndarray) -> None:
        """Compute the reference's attitude part for a preview with acceleration ``acc``
        ahead of the tick that will need it (:meth:`flightctl.loop.FlightLoop.fuse_ahead`)."""
        self._attitude_for(acc)

    def _attitude_for(self, acc: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_attitude_reference` of ``acc``, kept for the two accelerations used last."""
        kept = self._attitudes
        for i, entry in enumerate(kept):
            if entry[0].shape == acc.shape and np.array_equal(entry[0], acc):
                if i:
                    kept.reverse()   # the most recently used first
                return entry[1:]
        entry = (np.array(acc, float), *self._attitude_reference(acc))
        self._attitudes = [entry, *kept[:1]]
        return entry[1:]

    def _attitude_reference(self, acc: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(phi_r, theta_r, w_ff) for the preview acceleration ``acc``: the flat attitude and
        w_ff = [phi_r + tau phi_r', theta_r + tau theta_r', a_z] (clipped to the tilt limit),
        the angle rates by central differences (one-sided at the ends); read-only arrays."""
        phi, theta, _ = flat_attitude(acc, self.g, self.cfg.max_tilt_rad)
        n = acc.shape[0]
        ang = np.column_stack((phi, theta))
        rate = np.zeros((n, 2))
        if n >= 3:
            ts = self.cfg.ts_s
            rate[1:-1] = (ang[2:] - ang[:-2]) / (2.0 * ts)
            rate[0] = (ang[1] - ang[0]) / ts
            rate[-1] = (ang[-1] - ang[-2]) / ts
        w_ff = np.empty((n, NW))
        m = self.cfg.max_tilt_rad
        np.minimum(np.maximum(ang + self.loop.tau_s * rate, -m), m, out=w_ff[:, :2])
        w_ff[:, 2] = acc[:, 2]
        for kept in (phi, theta, w_ff):   # shared by every tick that reuses them
            kept.flags.writeable = False
        return phi, theta, w_ff

    def _problem(self, x: np.ndarray, target: TargetPreview
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(xa, Z0, D, lo, xr) of this tick's QP: the error state Z0 = [xa - xr_0 ;
        u_prev - w_ff,0], the feedforward drift D and the floor rows' lower bounds."""
        if target.steps != self.N:
            raise ValueError(f"preview has {target.steps} steps, the MPC horizon is {self.N}")
        xr, w_ff = self.reference(target)
        xa = np.array(x[:NXA], float)   # [p, v, phi, theta] of the 12-state
        err = xa[POS] - xr[0, POS]
        dist = math.sqrt(float(err @ err))
        if dist > self.cfg.max_position_error_m:  # reference governor, as in the motor MPC
            xr = xr.copy()
            xr[:, POS] += err * (1.0 - self.cfg.max_position_error_m / dist)
        Z0 = np.concatenate([xa - xr[0], self.u_prev - w_ff[0]])
        # The error state moves by -Ba dw_ff,k when the feedforward steps (CondensedQP's D).
        drift = np.zeros((self.N, NW))     # d_0 = 0, d_k = w_ff,k-1 - w_ff,k
        np.subtract(w_ff[:-2], w_ff[1:-1], out=drift[1:])
        D = drift.ravel()
        lo = (target.floor_z[1:] - xr[1:, IZ]).reshape(self.N, 1)
        return xa, Z0, D, lo, xr

    def rehearse(self, x: np.ndarray, target: TargetPreview) -> QpSolution:
        """Solve the QP :meth:`step` would solve now and apply nothing: ``u_prev`` and the
        failure counters stay as they were. The solver keeps the answer as its next warm
        start (PREFLIGHT plans the takeoff this way: :meth:`flightctl.loop.FlightLoop.tick`)."""
        _, Z0, D, lo, _ = self._problem(x, target)
        return self.qp.solve(Z0, D, self.u_prev, lo, self._no_upper)

    def step(self, x: np.ndarray, target: TargetPreview, force_failure: bool = False
             ) -> MpcResult:
        xa, Z0, D, lo, xr = self._problem(x, target)
        sol = self.qp.solve(Z0, D, self.u_prev, lo, self._no_upper)
        ok = sol.ok and not force_failure
        plan: PlannedPath | None = None
        if ok:
            du = sol.U[:NW].copy()
            if self.predict_states:
                Z = self.qp.predict(Z0, D, sol.U)
                pred8 = np.vstack([xa, Z[:, :NXA] + xr[1:]])
            else:
                pred8 = xa[None, :]   # rows 1..N are NaN below
                plan = PlannedPath(self.qp, Z0, D, sol.U, xa, xr)
            applied = Applied.MPC
            self.failures_in_row = 0
            planned = sol.U.reshape(self.N, NW)
        else:
            self.failed_solves += 1
            self.failures_in_row += 1
            if self.failures_in_row >= self.cfg.fallback_after:
                du = -self.K @ Z0
                applied = Applied.FALLBACK
            else:
                du = np.zeros(NW)
                applied = Applied.HOLD
            pred8 = xa[None, :]   # every row: the state held
            planned = np.zeros((self.N, NW))
        du = np.minimum(np.maximum(du, -self.du_max), self.du_max)
        u = np.minimum(np.maximum(self.u_prev + du, self.u_min), self.u_max)
        du = u - self.u_prev
        self.u_prev = u
        pred = np.zeros((self.N + 1, 12))
        pred[:, 0:NXA] = pred8
        if not self.predict_states:
            pred[1:] = np.nan
        return MpcResult(applied=applied, solver_status=sol.status if not force_failure
                         else "forced_failure", u=u.copy(), du=du, planned_du=planned,
                         predicted_x=pred, iterations=sol.iterations,
                         solve_time_s=sol.solve_time_s, slack=sol.slack,
                         failures_in_row=self.failures_in_row, plan=plan)

    def setpoint(self, u: np.ndarray) -> tuple[float, float, float]:
        """(roll, pitch, collective thrust) to send for the plan's ``u`` = [phi_c, theta_c,
        a_z]. The model's horizontal acceleration, g tan(theta_c) at hover thrust, must not
        shrink when the plan also sinks (a_z < 0 leaves only g + a_z of vertical thrust to tilt):
        tan(theta) = tan(theta_c) g / (g + a_z), the same for roll, within the tilt limit; then
        T = m (g + a_z) / (cos phi cos theta), with the angles the vehicle will settle at; the
        angles sent are those divided by the loop's DC gain."""
        g = self.g
        f = max(0.3 * g, g + float(u[2]))
        k, lim = g / f, self.u_max[0]
        roll = max(-lim, min(lim, math.atan(math.tan(float(u[0])) * k)))
        pitch = max(-lim, min(lim, math.atan(math.tan(float(u[1])) * k)))
        c = max(0.3, math.cos(roll) * math.cos(pitch))
        gain = self.loop.gain
        return roll / gain, pitch / gain, self.vehicle.mass_kg * f / c

    def thrust_n(self, u: np.ndarray) -> float:
        """Collective thrust for command ``u``: m (g + a_z) / (cos phi_c cos theta_c)."""
        c = max(0.3, math.cos(u[0]) * math.cos(u[1]))
        return self.vehicle.mass_kg * max(0.0, self.g + float(u[2])) / c

    def yaw_rate(self, yaw_rad: float) -> float:
        return -self.cfg.yaw_gain * math.atan2(math.sin(yaw_rad), math.cos(yaw_rad))
