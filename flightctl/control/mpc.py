"""The Delta-u MPC: formulation, per-tick update, failure handling and the LQR fallback.

Per tick the controller receives the measured (estimated) state x and the target preview,
solves the QP for the increments du_0..du_{N-1}, and applies u_0 = u_{-1} + du_0.
A result is applied only when OSQP reports 'solved' with finite values; otherwise the last
command is held (du = 0) and counted, and after ``fallback_after`` consecutive failures the
LQR fallback (the infinite-horizon controller of the same augmented model) takes over until a
solve succeeds again.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from scipy.linalg import solve_discrete_are

from flightctl.control.condensed import CondensedQP, QpSolution, StateRows
from flightctl.control.config import Formulation, MpcConfig, Terminal, default_move_blocks
from flightctl.control.reference import FeedforwardBuilder, TargetPreview
from flightctl.model.layout import IPHI, ITHETA, IZ, NU, NX, POS, VEL
from flightctl.model.linear import LinearModel
from flightctl.vehicle import Vehicle


class Applied(Enum):
    """What reached the vehicle this tick."""

    MPC = "mpc"
    """The solved plan's first step."""
    HOLD = "hold"
    """The solve failed: the last command held."""
    FALLBACK = "fallback"
    """A failure streak: the LQR fallback's command."""


@dataclass(frozen=True)
class MpcResult:
    """One tick of the controller. Commands are normalised motor commands m1..m4."""

    applied: Applied
    solver_status: str
    u: np.ndarray
    du: np.ndarray
    planned_du: np.ndarray  # (N, 4) the solved increments du_0..du_{N-1} (zeros when not MPC)
    predicted_x: np.ndarray  # (N+1, 12) predicted states x_0..x_N, world ENU
    iterations: int
    solve_time_s: float
    slack: float
    failures_in_row: int
    plan: PlannedPath | None = None
    """The predicted states left to compute (when the controller did not: ``predicted_x``
    rows 1..N are NaN then); None when ``predicted_x`` holds them or the solve failed."""


@dataclass(frozen=True)
class PlannedPath:
    """What the MPC's predicted positions follow from, kept so they can be computed off the
    control thread (the live view draws them):

        Z_1..Z_N = Phi Z_0 + Gam U + Gd D   (:meth:`CondensedQP.predict`),
        p_0 = x_0[0:3],   p_k = Z_k[0:3] + x_r,k[0:3]   (k = 1..N)

    with Z the error state against the reference x_r. The arrays are this tick's own (no
    later tick writes to them); ``qp``'s matrices are fixed once it is built."""

    qp: CondensedQP
    Z0: np.ndarray
    D: np.ndarray
    U: np.ndarray
    x0: np.ndarray
    xr: np.ndarray

    def positions(self) -> np.ndarray:
        """(N+1, 3) predicted positions p_0..p_N, world ENU [m]."""
        Z = self.qp.predict(self.Z0, self.D, self.U)
        return np.vstack([self.x0[None, 0:3], Z[:, 0:3] + self.xr[1:, 0:3]])


def _lqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray
         ) -> tuple[np.ndarray, np.ndarray]:
    """P from the DARE P = A'PA - A'PB (R + B'PB)^-1 B'PA + Q, and K = (R + B'PB)^-1 B'PA."""
    P = solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return P, K


class ErrorStateModel:
    """Augmented error model Z_k = [x_k - x_r,k ; u_{k-1} - u_ff,k-1] (16 states), input du:

        e_{k+1} = Ad e_k + Bd v_k,    v_k = v_{k-1} + du_k - (u_ff,k - u_ff,k-1)

    so  Z_{k+1} = [[Ad, Bd], [0, I]] Z_k + [[Bd], [I]] du_k + c_k,
        c_k = [-Bd du_ff,k ; -du_ff,k].

    The deviation dynamics use the hover Jacobians. The reference (x_r, u_ff) comes from the
    nonlinear flatness map, so it is consistent with the nonlinear model and its one-step
    residual is taken as zero: the hover-linear residual Ad x_r + Bd (u_ff - u*) - x_r,k+1
    would only report the linear model's own error at tilt (measured: it doubled the ellipse
    tracking error, 2.5 -> 5 cm).
    With no output integrators this pair is stabilisable, and the DARE terminal cost makes the
    unconstrained MPC equal the infinite-horizon LQR (its closed loop is checked stable).
    """

    def __init__(self, model: LinearModel, cfg: MpcConfig) -> None:
        self.model = model
        A, B = model.Ad, model.Bd
        nz = NX + NU
        self.Aa = np.block([[A, B], [np.zeros((NU, NX)), np.eye(NU)]])
        self.Ba = np.vstack([B, np.eye(NU)])
        q = np.concatenate([cfg.q_pos, cfg.q_vel, cfg.q_att, cfg.q_rate])
        self.Qa = np.diag(np.concatenate([q, np.full(NU, cfg.r_u)]))
        # A tiny weight on the command keeps the Riccati equation well posed when r_u = 0.
        Qdare = self.Qa + np.diag(np.r_[np.zeros(NX), np.full(NU, 1e-6)])
        self.R = cfg.r_du * np.eye(NU)
        P, K = _lqr(self.Aa, self.Ba, Qdare, self.R)
        self.P_N = P if cfg.terminal is Terminal.DARE else P + self.Qa
        self.K = K
        self.nz = nz
        self.max_error = cfg.max_position_error_m
        # Soft rows at the block ends: e_z >= floor - z_r (slack 0) and, with a tilt bound,
        # |phi_r + e_phi| <= max_tilt and |theta_r + e_theta| <= max_tilt (slack 1, so a tilt
        # violation never relaxes the floor). A row bounds only from below, so each angle
        # appears twice, once negated.
        self.max_tilt = cfg.max_tilt_rad
        S = np.eye(nz)[[IZ]]
        if self.max_tilt is None:
            self.rows = StateRows(S=S, soft=(True,))
        else:
            e = np.eye(nz)
            S = np.vstack([S, e[IPHI], -e[IPHI], e[ITHETA], -e[ITHETA]])
            self.rows = StateRows(S=S, soft=(True,) * 5, groups=(0, 1, 1, 1, 1),
                                  group_weights=(cfg.tilt_soft_weights,))

    def closed_loop_radius(self) -> float:
        """Spectral radius of Aa - Ba K, the unconstrained closed loop (< 1: stable)."""
        return float(np.max(np.abs(np.linalg.eigvals(self.Aa - self.Ba @ self.K))))

    def stage(self, x: np.ndarray, u_prev: np.ndarray, xr: np.ndarray, u_ff: np.ndarray,
              floor_z: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Z0, D (N*4: the drift in input space, CondensedQP), the floor rows' bounds (N, 1)
        and the (governed) reference used."""
        N = xr.shape[0] - 1
        # Reference governor: a far target is brought to within max_error of the vehicle by a
        # constant shift of the whole preview. The model is translation invariant, so the
        # drift is unchanged; the linear model then never sees an error it would answer with
        # a tilt it cannot fly.
        err = x[POS] - xr[0, POS]
        dist = float(np.linalg.norm(err))
        if dist > self.max_error:
            xr = xr.copy()
            xr[:, POS] += err * (1.0 - self.max_error / dist)
        Z0 = np.concatenate([x - xr[0], u_prev - u_ff[0]])
        # The error state moves by -Ba du_ff,k when the feedforward steps.
        D = -np.diff(u_ff[:-1], axis=0, prepend=u_ff[:1]).ravel()
        lo = (floor_z[1:] - xr[1:, IZ]).reshape(N, 1)
        if self.max_tilt is not None:
            m = self.max_tilt
            phi, theta = xr[1:, IPHI], xr[1:, ITHETA]
            lo = np.column_stack([lo, -m - phi, -m + phi, -m - theta, -m + theta])
        return Z0, D, lo, np.full(lo.shape, np.inf), xr

    def states(self, Z: np.ndarray, xr: np.ndarray, x0: np.ndarray) -> np.ndarray:
        return np.vstack([x0, Z[:, :NX] + xr[1:]])


class PaperModel:
    """The paper's controller state Z = [dx (12), e_p, e_v, p, v (3 each), u (4)], 28 states:

        dx_{k+1} = Ad dx_k + Bd du_k,     u_{k+1} = u_k + du_k
        [e_p, e_v, p, v]_{k+1} = [e_p, e_v, p, v]_k + [Cp; Cv; Cp; Cv] dx_{k+1}

    with the reference held constant over the horizon ("tracking design 4"). Stage cost
    Q1 |e_p|^2 + Q2 |e_v|^2 + du' R du; terminal: the DARE of (Ad, Bd) padded with zeros
    (or plus Q). Hard constraints |d v| <= 1, e_z >= 0 (eq. 11).
    """

    IDX_DX = slice(0, 12)
    IDX_EP = slice(12, 15)
    IDX_EV = slice(15, 18)
    IDX_P = slice(18, 21)
    IDX_V = slice(21, 24)
    IDX_U = slice(24, 28)

    def __init__(self, model: LinearModel, cfg: MpcConfig) -> None:
        self.model = model
        A, B = model.Ad, model.Bd
        nz = 28
        Cp = np.eye(NX)[POS]
        Cv = np.eye(NX)[VEL]
        Aa = np.zeros((nz, nz))
        Ba = np.zeros((nz, NU))
        Aa[0:12, 0:12] = A
        Ba[0:12] = B
        for rows, C in ((self.IDX_EP, Cp), (self.IDX_EV, Cv), (self.IDX_P, Cp),
                        (self.IDX_V, Cv)):
            Aa[rows, rows] = np.eye(3)
            Aa[rows, 0:12] = C @ A
            Ba[rows] = C @ B
        Aa[self.IDX_U, self.IDX_U] = np.eye(NU)
        Ba[self.IDX_U] = np.eye(NU)
        self.Aa, self.Ba, self.nz = Aa, Ba, nz
        Qa = np.zeros((nz, nz))
        Qa[self.IDX_EP, self.IDX_EP] = cfg.paper_q1 * np.eye(3)
        Qa[self.IDX_EV, self.IDX_EV] = cfg.paper_q2 * np.eye(3)
        self.Qa = Qa
        self.R = cfg.paper_r * np.eye(NU)
        # DARE of the unaugmented system with the tuned weights on position and velocity;
        # yaw does not reach position at hover, so it gets a tiny weight to be detectable.
        q12 = np.r_[np.full(3, cfg.paper_q1), np.full(3, cfg.paper_q2), np.full(6, 1e-6)]
        P12, _ = _lqr(A, B, np.diag(q12), self.R)
        P = np.zeros((nz, nz))
        P[0:12, 0:12] = P12
        self.P_N = P if cfg.terminal is Terminal.DARE else P + Qa
        rows_sel = [3, 4, 5, 12 + IZ]  # dx rows of the velocity, and e_z
        self.rows = StateRows(S=np.eye(nz)[rows_sel], soft=(False, False, False, False))

    def stage(self, x: np.ndarray, x_prev: np.ndarray, u_prev: np.ndarray,
              ref_pos: np.ndarray, ref_vel: np.ndarray, N: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, None]:
        Z0 = np.concatenate([x - x_prev, x[POS] - ref_pos, x[VEL] - ref_vel, x[POS], x[VEL],
                             u_prev])
        D = np.zeros(N * NU)
        lo = np.tile(np.array([-1.0, -1.0, -1.0, 0.0]), (N, 1))
        hi = np.tile(np.array([1.0, 1.0, 1.0, np.inf]), (N, 1))
        return Z0, D, lo, hi, None

    def states(self, Z: np.ndarray, x0: np.ndarray) -> np.ndarray:
        return np.vstack([x0, x0 + np.cumsum(Z[:, self.IDX_DX], axis=0)])


class MpcController:
    """The Delta-u MPC over OSQP with hold-and-fallback on failure (see the module docstring)."""

    def __init__(self, vehicle: Vehicle, model: LinearModel, cfg: MpcConfig) -> None:
        if abs(model.ts - cfg.ts_s) > 1e-12:
            raise ValueError(f"model sample time {model.ts} s differs from the MPC's {cfg.ts_s} s")
        self.cfg = cfg
        self.vehicle = vehicle
        self.model = model
        self.N = cfg.horizon
        lead = vehicle.motor_time_constant_s if cfg.ff_lead_s is None else cfg.ff_lead_s
        self.feedforward = FeedforwardBuilder(vehicle, cfg.ts_s, max_tilt_rad=cfg.ff_max_tilt_rad,
                                              lead_s=lead,
                                              max_differential=cfg.ff_max_differential)
        self.fallback = ErrorStateModel(model, cfg)
        self.form: ErrorStateModel | PaperModel
        if cfg.formulation is Formulation.PAPER:
            self.form = PaperModel(model, cfg)
        else:
            self.form = self.fallback
        u_lo = np.full(NU, vehicle.command_min)
        u_hi = np.full(NU, vehicle.command_max)
        self.u_min, self.u_max = u_lo, u_hi
        self.du_max = np.full(NU, cfg.du_max)
        if cfg.formulation is Formulation.PAPER:
            self.blocks: tuple[int, ...] = (1,) * self.N  # the paper: one move per step
        else:
            self.blocks = cfg.move_blocks or default_move_blocks(self.N)
        self.qp = CondensedQP(self.form.Aa, self.form.Ba, self.form.Qa, self.form.P_N,
                              self.form.R, self.N, self.du_max, u_lo, u_hi, self.form.rows,
                              cfg.floor_soft_weights, cfg.solver, self.blocks)
        self.u_prev = model.trim_u.copy()
        self._x_prev: np.ndarray | None = None
        self.failures_in_row = 0
        self.failed_solves = 0
        self.fallback_ticks = 0

    def _clip(self, du: np.ndarray) -> np.ndarray:
        du = np.minimum(np.maximum(du, -self.du_max), self.du_max)
        return np.minimum(np.maximum(self.u_prev + du, self.u_min), self.u_max) - self.u_prev

    def _problem(self, x: np.ndarray, x_prev: np.ndarray, target: TargetPreview
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                            np.ndarray]:
        """(Z0, D, lo, hi, xr, u_ff) of this tick's QP (the formulation's ``stage``)."""
        if target.steps != self.N:
            raise ValueError(f"preview has {target.steps} steps, the MPC horizon is {self.N}")
        xr, u_ff = self.feedforward.build(target)
        if isinstance(self.form, PaperModel):
            Z0, D, lo, hi, _ = self.form.stage(x, x_prev, self.u_prev, target.pos[0],
                                               target.vel[0], self.N)
        else:
            Z0, D, lo, hi, xr = self.form.stage(x, self.u_prev, xr, u_ff, target.floor_z)
        return Z0, D, lo, hi, xr, u_ff

    def rehearse(self, x: np.ndarray, target: TargetPreview) -> QpSolution:
        """Solve the QP :meth:`step` would solve now and apply nothing: ``u_prev``, the
        previous state and the failure counters stay as they were; the solver keeps the answer
        as its next warm start (PREFLIGHT plans the takeoff this way)."""
        x_prev = x if self._x_prev is None else self._x_prev
        Z0, D, lo, hi, _, _ = self._problem(x, x_prev, target)
        return self.qp.solve(Z0, D, self.u_prev, lo, hi)

    def step(self, x: np.ndarray, target: TargetPreview, force_failure: bool = False
             ) -> MpcResult:
        """One control tick from the state estimate ``x`` (12) and the target preview."""
        x_prev = x if self._x_prev is None else self._x_prev
        Z0, D, lo, hi, xr, u_ff = self._problem(x, x_prev, target)
        self._x_prev = x.copy()
        sol = self.qp.solve(Z0, D, self.u_prev, lo, hi)
        ok = sol.ok and not force_failure
        if ok:
            U = sol.U
            planned = U.reshape(self.N, NU)
            du = U[:NU].copy()
            Z = self.qp.predict(Z0, D, U)
            if isinstance(self.form, PaperModel):
                pred = self.form.states(Z, x)
            else:
                pred = self.form.states(Z, xr, x)
            self.failures_in_row = 0
            applied = Applied.MPC
        else:
            self.failed_solves += 1
            self.failures_in_row += 1
            if self.failures_in_row >= self.cfg.fallback_after:
                Zf, _, _, _, _ = self.fallback.stage(x, self.u_prev, xr, u_ff, target.floor_z)
                du = self._clip(-self.fallback.K @ Zf)
                applied = Applied.FALLBACK
                self.fallback_ticks += 1
            else:
                du = np.zeros(NU)
                applied = Applied.HOLD
            pred = np.vstack([x] * (self.N + 1))
            planned = np.zeros((self.N, NU))
        du = self._clip(du)
        u = self.u_prev + du
        self.u_prev = u
        return MpcResult(applied=applied, solver_status=sol.status if not force_failure
                         else "forced_failure", u=u.copy(), du=du, planned_du=planned,
                         predicted_x=pred,
                         iterations=sol.iterations, solve_time_s=sol.solve_time_s,
                         slack=sol.slack, failures_in_row=self.failures_in_row)
