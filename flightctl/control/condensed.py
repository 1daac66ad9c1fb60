"""A condensed linear MPC: the QP in the input increments U = [du_0 .. du_{N-1}] (and slacks).

Augmented dynamics with a known drift that enters through the inputs (the feedforward's
changes: the error state moves by Ba d_k when the reference input steps by -d_k):

    Z_{k+1} = Aa Z_k + Ba (du_k + d_k),       k = 0 .. N-1

stacked as Z = Phi Z_0 + Gam U + Gd D with Z = [Z_1 .. Z_N], D = [d_0 .. d_{N-1}] and
Gd = Gc (I_N kron Ba), Gc the stacked drift map of a general c_k. Keeping the drift in input
space makes every per-tick product N nu wide instead of N nz (3.7x fewer flops for the
attitude MPC).
Cost (OSQP form, 1/2 x' P x + q' x with x = [U, s]):

    J = sum_{k=1}^{N-1} Z_k' Qa Z_k + Z_N' P_N Z_N + sum_k du_k' R du_k + w2 s^2 + w1 s
      = U' H U + 2 (Gam' Qbar (Phi Z_0 + Gc C))' U + const,     H = Gam' Qbar Gam + Rbar

Constraints (rows built once, bounds updated per tick):
    |du_k| <= du_max                                    (box)
    u_min <= u_{-1} + sum_{j<=k} du_j <= u_max          (command range)
    lo_k <= S Z_k (+ s_g for soft rows of group g),  S Z_k <= hi_k   (state rows), s >= 0

Move blocking: du is held over blocks of steps, U = Mb W with W the per-block increments, so
the QP has 4 x (number of blocks) variables; the range and state rows are imposed at the block
ends (u is linear in k inside a block, so its extremes are at the block ends).

Matrices are fixed after construction, so OSQP factorises its KKT system once; a tick only
updates q, l and u.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from flightctl.control.daqp_qp import DaqpQP
from flightctl.errors import ConfigError, SolverError


def stacked_prediction(Aa: np.ndarray, Ba: np.ndarray, N: int
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Phi (N nz x nz), Gam (N nz x N nu), Gc (N nz x N nz) with Z = Phi Z0 + Gam U + Gc C."""
    nz, nu = Ba.shape
    powers = [np.eye(nz)]
    for _ in range(N):
        powers.append(Aa @ powers[-1])
    Phi = np.vstack(powers[1:])
    Gam = np.zeros((N * nz, N * nu))
    Gc = np.zeros((N * nz, N * nz))
    for k in range(N):          # row block k is Z_{k+1}
        for j in range(k + 1):  # input du_j, drift c_j
            Apow = powers[k - j]
            Gam[k * nz:(k + 1) * nz, j * nu:(j + 1) * nu] = Apow @ Ba
            Gc[k * nz:(k + 1) * nz, j * nz:(j + 1) * nz] = Apow
    return Phi, Gam, Gc


@dataclass(frozen=True)
class StateRows:
    """Rows S (nc x nz) of the augmented state constrained at every step k = 1..N.

    ``soft[i]`` rows get a slack on their lower bound (lo - s <= S Z); the rest are hard.
    ``groups[i]`` is the slack a soft row uses (default: all share slack 0), so unrelated
    constraints (the floor, the tilt) do not relax each other; slack 0 is weighted by the QP's
    ``slack_weights``, slack j >= 1 by ``group_weights[j - 1]`` (quadratic, linear).
    """

    S: np.ndarray
    soft: tuple[bool, ...]
    groups: tuple[int, ...] | None = None
    group_weights: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class SolverSettings:
    """OSQP settings. A result is accepted only with status 'solved' (never 'inaccurate')."""

    eps_abs: float = 1e-4
    """OSQP's absolute tolerance on the residuals."""
    eps_rel: float = 1e-4
    """OSQP's relative tolerance on the residuals."""
    max_iter: int = 400
    """ADMM iterations before OSQP gives up (the result is then not applied)."""
    time_limit_s: float = 0.005
    """OSQP's wall-clock limit per solve; a solve over it is not applied."""
    polish: bool = False
    """Polish the solution (an extra factorisation; off for the 10 ms tick)."""
    rho: float = 0.1
    """ADMM step size at setup."""
    adaptive_rho: bool = True
    """Let OSQP re-estimate rho during the solve."""
    adaptive_rho_interval: int = 25
    """Iterations between rho re-estimates."""
    adaptive_rho_tolerance: float = 5.0
    """OSQP updates rho when its estimate differs from the current rho by this factor."""
    check_termination: int = 5
    """Iterations between OSQP's convergence checks."""
    backend: str = "osqp"
    """The QP solver: osqp (ADMM, eps above) or daqp (dual active set, exact to 1e-6;
    flightctl.control.daqp_qp). Either way a failed solve is never applied."""

    def __post_init__(self) -> None:
        if self.backend not in QP_BACKENDS:
            raise ConfigError(f"QP solver must be one of {', '.join(QP_BACKENDS)}, got "
                              f"{self.backend!r}")


QP_BACKENDS = ("osqp", "daqp")

LIFTED_TIME_LIMIT_S = 1e10
"""The wall-clock limit of a solver in a lock-step run: none in practice. A lock-step result
must depend only on its seed, not on how loaded the machine is (under load a 0.2 ms solve can
take 5 ms and be refused); ``max_iter`` still bounds every solve."""


def without_time_limit(settings: SolverSettings) -> SolverSettings:
    """``settings`` with the wall-clock limit lifted (:data:`LIFTED_TIME_LIMIT_S`)."""
    return replace(settings, time_limit_s=LIFTED_TIME_LIMIT_S)


@dataclass(frozen=True)
class QpSolution:
    """What one solve returned, before the controller decides whether to apply it."""

    ok: bool
    status: str
    U: np.ndarray
    slack: float
    iterations: int
    solve_time_s: float
    slacks: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Every slack (slack 0 first, = ``slack``)."""


QpObserver = Callable[[tuple[Any, ...], tuple[np.ndarray, np.ndarray, np.ndarray], "QpSolution"],
                      None]
"""Called after every solve with the solve's arguments, OSQP's vectors (q, l, u) and the
solution (the bench records QP sequences through it)."""


class CondensedQP:
    """The QP of a condensed MPC, set up once (see the module docstring)."""

    observer: QpObserver | None = None

    def __init__(self, Aa: np.ndarray, Ba: np.ndarray, Qa: np.ndarray, P_N: np.ndarray,
                 R: np.ndarray, N: int, du_max: np.ndarray, u_min: np.ndarray,
                 u_max: np.ndarray, rows: StateRows | None, slack_weights: tuple[float, float],
                 settings: SolverSettings, blocks: tuple[int, ...] | None = None) -> None:
        nz, nu = Ba.shape
        if N < 1:
            raise SolverError(f"horizon must be >= 1, got {N}")
        blocks = tuple(blocks) if blocks else (1,) * N
        if sum(blocks) != N or min(blocks) < 1:
            raise SolverError(f"move blocks {blocks} must be positive and sum to N = {N}")
        self.N, self.nz, self.nu = N, nz, nu
        self.blocks = blocks
        nb = len(blocks)
        block_of_step = np.repeat(np.arange(nb), blocks)
        Mb = np.kron(np.eye(nb)[block_of_step], np.eye(nu))  # (N nu, nb nu)
        self.Mb = Mb
        ends = np.cumsum(blocks) - 1  # step index (0-based: du_k) at each block end
        self.Phi, self.Gam, self.Gc = stacked_prediction(Aa, Ba, N)
        Qbar = sp.block_diag([Qa] * (N - 1) + [P_N]).toarray()
        Rbar = np.kron(np.eye(N), R)
        GamB = self.Gam @ Mb
        H = GamB.T @ Qbar @ GamB + Mb.T @ Rbar @ Mb
        H = 0.5 * (H + H.T)
        GtQ = GamB.T @ Qbar
        self.Gd = self.Gc @ np.kron(np.eye(N), Ba)
        # The linear cost's map from [Z0 ; D]: 2 Gam' Qbar [Phi, Gd] (scaled below).
        cost_map = 2.0 * GtQ @ np.hstack([self.Phi, self.Gd])
        self.du_max = np.asarray(du_max, float)
        self.u_min = np.asarray(u_min, float)
        self.u_max = np.asarray(u_max, float)
        self.rows = rows
        nU = nb * nu
        self.n_free = nU
        self.has_slack = rows is not None and any(rows.soft)
        groups: tuple[int, ...] = ()
        weights = [tuple(slack_weights)]
        if rows is not None:
            groups = rows.groups if rows.groups is not None else (0,) * len(rows.soft)
            if len(groups) != len(rows.soft) or min(groups, default=0) < 0 or \
                    max(groups, default=0) > len(rows.group_weights):
                raise SolverError(f"slack groups {groups} do not match the rows' weights")
            weights += [tuple(w) for w in rows.group_weights]
        self.n_slack = len(weights) if self.has_slack else 0
        nx = nU + self.n_slack
        self.n_var = nx

        # The cost is scaled so that its largest curvature is 1: ADMM's step size rho is then
        # on the same scale as the constraints (the solution does not change).
        self.cost_scale = 1.0 / float(np.max(np.diag(2.0 * H)))
        P = np.zeros((nx, nx))
        P[:nU, :nU] = 2.0 * H * self.cost_scale
        self._q_slack = np.array([w[1] for w in weights]) * self.cost_scale
        for j in range(self.n_slack):
            P[nU + j, nU + j] = 2.0 * weights[j][0] * self.cost_scale
        row_blocks = [np.hstack([np.eye(nU), np.zeros((nU, nx - nU))])]
        # u_k - u_{-1} = sum_{j<=k} du_j, at the block ends.
        cum = np.kron(np.tril(np.ones((N, N)))[ends], np.eye(nu)) @ Mb
        row_blocks.append(np.hstack([cum, np.zeros((nU, nx - nU))]))
        self._S_big: np.ndarray | None = None
        self._row_steps = ends
        # Per tick, the scaled linear cost and the state rows' free response in one product:
        # [q_U ; free] = [cost_map * cost_scale ; S_big [Phi, Gd]] [Z0 ; D].
        vector_rows = [cost_map * self.cost_scale]
        if rows is not None:
            nc = rows.S.shape[0]
            pick = np.zeros((nb, N))
            pick[np.arange(nb), ends] = 1.0  # Z_{k+1} after du_k: row block k of the stack
            S_big = np.kron(pick, rows.S)
            self._S_big = S_big
            A_state = S_big @ GamB
            slack_col = np.zeros((nb * nc, nx - nU))
            if self.has_slack:
                for i, (soft, g) in enumerate(zip(rows.soft, groups, strict=True)):
                    if soft:
                        slack_col[i::nc, g] = 1.0
            row_blocks.append(np.hstack([A_state, slack_col]))
            vector_rows.append(S_big @ np.hstack([self.Phi, self.Gd]))
        if self.has_slack:
            row_blocks.append(np.hstack([np.zeros((self.n_slack, nU)), np.eye(self.n_slack)]))
        self._vector_map = np.vstack(vector_rows)
        self._z0_d = np.empty(nz + N * nu)
        A = np.vstack(row_blocks)
        self._n_rows = A.shape[0]
        self._l = np.full(self._n_rows, -np.inf)
        self._u = np.full(self._n_rows, np.inf)
        self._l[:nU] = -np.tile(self.du_max, nb)
        self._u[:nU] = np.tile(self.du_max, nb)
        if self.has_slack:
            self._l[-self.n_slack:] = 0.0
        self._setup_args = (P, A, settings)
        self._daqp: DaqpQP | None = None
        if settings.backend == "daqp":
            simple = np.r_[np.arange(nU), np.arange(self._n_rows - self.n_slack, self._n_rows)]
            self._daqp = DaqpQP(P, A, simple, settings.time_limit_s, settings.max_iter)
        self._solver = self._new_solver()
        self._infty = float(self._solver.constant("OSQP_INFTY"))
        self._lo_c, self._hi_c = np.empty(self._n_rows), np.empty(self._n_rows)
        self._native = _native_solver(self._solver)
        self._prime()
        self._scratch: CondensedQP | None = None
        self._last_vectors: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def osqp_problem(self) -> tuple[sp.csc_matrix, sp.csc_matrix, dict[str, Any]]:
        """What OSQP is set up with: P (upper triangle), A and the settings keywords."""
        P, A, settings = self._setup_args
        return sp.csc_matrix(np.triu(P)), sp.csc_matrix(A), dict(
            eps_abs=settings.eps_abs, eps_rel=settings.eps_rel, max_iter=settings.max_iter,
            time_limit=settings.time_limit_s, polishing=settings.polish, warm_starting=True,
            rho=settings.rho, adaptive_rho=settings.adaptive_rho,
            adaptive_rho_interval=settings.adaptive_rho_interval,
            adaptive_rho_tolerance=settings.adaptive_rho_tolerance,
            check_termination=settings.check_termination, verbose=False)

    def _new_solver(self) -> osqp.OSQP:
        P, A, kwargs = self.osqp_problem()
        solver = osqp.OSQP()
        solver.setup(P, np.zeros(self.n_var), A, self._l, self._u, **kwargs)
        return solver

    def prepare_warm_up(self) -> None:
        """Set up the scratch solver :meth:`warm_up` uses (an OSQP setup: do it before the
        loop starts, not in a tick's slot)."""
        if self._scratch is None:
            self._scratch = copy.copy(self)
            scratch = self._scratch
            scratch._solver = self._new_solver()
            scratch._native = _native_solver(scratch._solver)
            scratch._lo_c, scratch._hi_c = np.empty(self._n_rows), np.empty(self._n_rows)
            scratch._prime()

    def warm_up(self) -> None:
        """Solve the last tick's QP again on the scratch solver (its own OSQP workspace; this
        one's iterates, the next tick's warm start, are not touched): OSQP's code paths run
        just before a real-time tick (see :meth:`flightctl.loop.FlightLoop.warm_up`)."""
        if self._scratch is not None and self._last_vectors is not None:
            if self._daqp is not None:
                self._daqp.solve(*self._last_vectors)   # the next tick starts from here too
            else:
                self._scratch._solve_osqp(*self._last_vectors)

    def _prime(self) -> None:
        """One solve at setup, of the zero-cost problem with every row bounded (x = 0, the
        cold start's own warm start, is its answer). OSQP charges its setup time to the first
        solve's time limit, and a bounds update that turns a row from free (both bounds
        infinite) to bounded refactorises the KKT system, charged to the next solve: the first
        tick's solve failed with no iterations whenever the setup or that refactorisation
        took longer than the limit (a loaded machine; a large horizon). Bounding the free rows
        here (-1 <= row <= 1) gives every row a bounded type at setup, which the ticks'
        bounds keep unless a caller leaves a row free on both sides."""
        lo = np.where(np.isfinite(self._l), self._l, -1.0)
        hi = np.where(np.isfinite(self._u), self._u, 1.0)
        self._solve_osqp(np.zeros(self.n_var), lo, hi)

    def _solve_osqp(self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray
                    ) -> tuple[int, str, int, np.ndarray | None]:
        """(status value, status, iterations, x) of OSQP on the updated vectors. Through the
        compiled solver the wrapper holds when it has the methods used (osqp 1.x): the same
        calls the wrapper's ``update``/``solve`` make, without their per-call bookkeeping (a
        settings lookup per bound, a namespace of every info field, the derivative cache),
        which cost more than the ADMM iterations themselves on the flight loop's small QP.
        The bounds are clipped to +-OSQP_INFTY as the wrapper does."""
        native = self._native
        if native is None:
            self._solver.update(q=q, l=lo, u=hi)
            res = self._solver.solve(raise_error=False)
            return int(res.info.status_val), str(res.info.status), int(res.info.iter), res.x
        np.maximum(lo, -self._infty, out=self._lo_c)
        np.minimum(hi, self._infty, out=self._hi_c)
        native.update_data_vec(q=q, l=self._lo_c, u=self._hi_c)
        native.solve()
        info = native.info
        return int(info.status_val), str(info.status), int(info.iter), native.solution.x

    def expand(self, W: np.ndarray) -> np.ndarray:
        """Per-step increments U = Mb W (N*nu) from the per-block solution W."""
        return self.Mb @ W

    def predict(self, Z0: np.ndarray, D: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Z = Phi Z0 + Gam U + Gd D as an (N, nz) array of Z_1..Z_N (U per step)."""
        return (self.Phi @ Z0 + self.Gam @ U + self.Gd @ D).reshape(self.N, self.nz)

    def solve(self, Z0: np.ndarray, D: np.ndarray, u_prev: np.ndarray,
              row_lo: np.ndarray | None = None, row_hi: np.ndarray | None = None
              ) -> QpSolution:
        """Update the vectors for this tick and solve. ``D`` (N nu) is the drift in input
        space (module docstring); ``row_lo``/``row_hi`` are (N, nc), one row per step
        k = 1..N; only the block ends are imposed. Returns U per step."""
        nu = self.nu
        nb = len(self.blocks)
        nU = self.n_free
        z0_d = self._z0_d
        z0_d[:self.nz], z0_d[self.nz:] = Z0, D
        mapped = self._vector_map @ z0_d
        q = np.empty(self.n_var)
        q[:nU] = mapped[:nU]
        if self.has_slack:
            q[nU:] = self._q_slack
        lo, hi = self._l, self._u
        lo[nU:2 * nU].reshape(nb, nu)[:] = self.u_min - u_prev   # the same range every block
        hi[nU:2 * nU].reshape(nb, nu)[:] = self.u_max - u_prev
        if self._S_big is not None:
            free = mapped[nU:]
            n_state = free.size
            sl = slice(2 * nU, 2 * nU + n_state)
            steps = self._row_steps
            lo[sl] = (-np.inf if row_lo is None else row_lo[steps].ravel()) - free
            hi[sl] = (np.inf if row_hi is None else row_hi[steps].ravel()) - free
        if self._scratch is not None:
            self._last_vectors = (q, lo.copy(), hi.copy())
        t0 = time.perf_counter()
        if self._daqp is not None:
            solved, status, iterations, x = self._daqp.solve(q, lo, hi)
        else:
            status_val, status, iterations, x = self._solve_osqp(q, lo, hi)
            solved = status_val == _SOLVED
        elapsed = time.perf_counter() - t0
        if x is None or not solved or not np.isfinite(x).all():
            sol = QpSolution(ok=False, status=status, U=np.zeros(self.N * nu), slack=0.0,
                             iterations=iterations, solve_time_s=elapsed,
                             slacks=np.zeros(self.n_slack))
        else:
            slacks = np.asarray(x[nU:], float).copy()
            sol = QpSolution(ok=True, status=status, U=self.Mb @ np.asarray(x[:nU]),
                             slack=float(slacks[0]) if slacks.size else 0.0,
                             iterations=iterations, solve_time_s=elapsed, slacks=slacks)
        if self.observer is not None:
            self.observer((Z0, D, u_prev, row_lo, row_hi), (q, lo.copy(), hi.copy()), sol)
        return sol


_SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)
_NATIVE_METHODS = ("update_data_vec", "solve", "info", "solution")
_WRAPPER_HOOKS = (osqp.OSQP.update, osqp.OSQP.solve)  # as imported, before anyone patches osqp


def _native_solver(solver: osqp.OSQP) -> Any | None:
    """The wrapper's compiled solver object if it offers what :meth:`CondensedQP._solve_osqp`
    calls, else None (the public wrapper is used). A wrapper subclass that hooks ``update``
    or ``solve`` (the benchmark's recorder) keeps the public path, hooks and all."""
    cls = type(solver)
    if (cls.update, cls.solve) != _WRAPPER_HOOKS:
        return None
    native = getattr(solver, "_solver", None)
    return native if all(hasattr(native, m) for m in _NATIVE_METHODS) else None
