"""The condensed MPC's QP on DAQP, a dual active-set solver: exact up to its primal tolerance
(1e-6), where OSQP's ADMM stops at eps 1e-4 with du up to a fifth of du_max off the optimum.

The same problem as OSQP's (:mod:`flightctl.control.condensed`),

    min 1/2 x' P x + q' x   s.t.   l <= A x <= u,

in DAQP's form: the rows of A that bound one variable each (the input increments' box, the
slacks' lower bound) become its simple bounds, in variable order; the others stay general
rows. P and A are fixed, so a :class:`daqp.Model` is set up once and each tick only updates
q and the bounds (the model starts from the last solve's active set). Infinite bounds are
DAQP's +-1e30.

A result is taken only with exit flag 1 (optimal) within ``time_limit_s`` of wall time:
anything else (infeasible, cycling, the iteration or time limit) is a failed solve, never
applied.
"""

from __future__ import annotations

import time

import daqp
import numpy as np

DAQP_INF = 1e30
EXIT_NAMES = {1: "solved", 2: "solved_soft", -1: "primal_infeasible", -2: "cycling",
              -3: "unbounded", -4: "iteration_limit", -5: "nonconvex",
              -6: "overdetermined_initial_set"}


class DaqpQP:
    """DAQP on the condensed QP. ``simple_rows``: the row of A bounding each variable, in
    variable order; the other rows are general."""

    def __init__(self, P: np.ndarray, A: np.ndarray, simple_rows: np.ndarray,
                 time_limit_s: float, max_iter: int) -> None:
        n_rows = A.shape[0]
        general = np.setdiff1d(np.arange(n_rows), simple_rows)
        self.order = np.r_[simple_rows, general].astype(int)
        self.time_limit_s = time_limit_s
        self.model = daqp.Model()
        n = len(self.order)
        self._up, self._lo = np.empty(n), np.empty(n)
        self.model.setup(np.ascontiguousarray(P), np.zeros(P.shape[0]),
                         np.ascontiguousarray(A[general]), np.full(n, DAQP_INF),
                         np.full(n, -DAQP_INF), np.zeros(n, dtype=np.int32))
        self.model.settings = {"iter_limit": max(max_iter, 100)}

    def solve(self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray
              ) -> tuple[bool, str, int, np.ndarray | None]:
        """(ok, status, iterations, x) for this tick's vectors (OSQP's row order)."""
        np.clip(hi[self.order], -DAQP_INF, DAQP_INF, out=self._up)
        np.clip(lo[self.order], -DAQP_INF, DAQP_INF, out=self._lo)
        t0 = time.perf_counter()
        self.model.update(f=q, bupper=self._up, blower=self._lo)
        x, _, flag, info = self.model.solve()
        iterations = int(info.get("iterations", 0)) if isinstance(info, dict) else 0
        if time.perf_counter() - t0 > self.time_limit_s:
            return False, "time_limit_reached", iterations, None
        return flag == 1, EXIT_NAMES.get(int(flag), f"exit_{int(flag)}"), iterations, \
            np.asarray(x, float)
