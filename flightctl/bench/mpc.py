"""MPC solve-time benchmark: our OSQP setup against peers on the same recorded QP sequences.

1. **Record.** For each preset and horizon N, the lock-step closed loop (``sim.lockstep``) flies
   the line and the ellipse; every tick's QP is captured where the controller hands it to
   OSQP: the fixed matrices P, A (once, at setup), and per tick the vectors q, l, u, plus the
   inputs of ``CondensedQP.solve`` (Z0, C, u_prev, row bounds) and OSQP's answer.
2. **Ours.** A fresh controller replays the inputs through ``CondensedQP.solve`` (building q and
   the bounds from the state, OSQP ``update`` + ``solve``, warm-started from the previous tick
   as in flight): that is the MPC's per-tick QP cost, timed with ``time.perf_counter`` under a
   single BLAS thread. The OSQP-only part (``update`` + ``solve``) is reported beside it.
3. **Peers.** The same P, q, A, l, u go to DAQP, ProxQP, PIQP and Clarabel through qpsolvers
   (the row ``l <= A x <= u`` split into simple bounds and one-sided rows; warm-started from that
   solver's previous solution where qpsolvers passes it on; eps 1e-4 where the solver has such
   tolerances), and to OSQP's generated C code when it builds here. Each peer's solution is
   compared with ours (max |du difference| on ticks both solved), so a wrong answer cannot look
   fast. Solvers are interleaved per QP so that the machine's stalls fall on all of them alike.

Timing covers what each solver needs per tick given the QP: qpsolvers' per-call conversion and
the peer's setup (none of them keeps a factorisation between calls through qpsolvers), our
vector building and OSQP's cached factorisation.
"""

from __future__ import annotations

import hashlib
import importlib
import os
import shutil
import subprocess
import sys
import time
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from flightctl.control import condensed
from flightctl.control.config import preset
from flightctl.control.mpc import MpcController
from flightctl.model.linear import hover_model
from flightctl.realtime import single_threaded_blas
from flightctl.vehicle import Vehicle, load_vehicle

HORIZONS: tuple[int, ...] = (5, 10, 20, 30)
PRESETS: tuple[str, ...] = ("default", "paper")
SCENARIOS: tuple[str, ...] = ("line", "ellipse")
PEERS: tuple[str, ...] = ("daqp", "proxqp", "piqp", "clarabel")
OURS = "osqp"
CODEGEN = "osqp-codegen"
OSQP_INF = 1e30
# A peer whose plan differs from ours by more than this on some tick is flagged (du is in
# normalised motor command; the box is |du| <= 0.05, OSQP's eps is 1e-4 on the scaled cost).
DU_TOLERANCE = 2e-2
FEASIBILITY_TOL = 1e-3  # max row violation accepted from a solver that reports no status


def _violation(A: sp.csc_matrix, x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Largest violation of ``lo <= A x <= hi``."""
    ax = A @ x
    return float(max(np.max(lo - ax, initial=0.0), np.max(ax - hi, initial=0.0)))


def reference_solutions(seq: QpSequence, eps: float = 1e-7) -> None:
    """Solve every QP of ``seq`` tightly (OSQP, eps ``eps``, polished, no time limit) and keep
    it as ``tick.ref``: the yardstick for every solver's accuracy, ours included."""
    settings = {**seq.settings, "eps_abs": eps, "eps_rel": eps, "max_iter": 100_000,
                "time_limit": 1e10, "polishing": True}
    s = osqp.OSQP()
    t0 = seq.ticks[0]
    s.setup(seq.P, t0.q, seq.A, t0.l, t0.u, **settings)
    for t in seq.ticks:
        s.update(q=t.q, l=t.l, u=t.u)
        r = s.solve(raise_error=False)
        solved = r.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        t.ref = np.asarray(r.x, float).copy() if solved and np.all(np.isfinite(r.x)) else None


@dataclass
class QpTick:
    """One recorded QP: OSQP's vectors, the controller's inputs to them, and our answer."""

    q: np.ndarray
    l: np.ndarray  # noqa: E741 - OSQP's name
    u: np.ndarray
    args: tuple[Any, ...]  # (Z0, C, u_prev, row_lo, row_hi) of CondensedQP.solve
    x: np.ndarray | None   # our solution (None when OSQP did not report 'solved')
    status: str
    iterations: int
    ref: np.ndarray | None = None  # a tight reference solution (see ``reference_solutions``)


@dataclass
class QpSequence:
    """The QPs one closed-loop run posed (fixed P and A, per-tick vectors)."""

    preset: str
    N: int
    scenario: str
    P: sp.csc_matrix        # upper triangle, as given to OSQP
    A: sp.csc_matrix
    settings: dict[str, Any]
    n_free: int             # leading variables that are du (the rest: the slack)
    ticks: list[QpTick] = field(default_factory=list)


def _copy(v: Any) -> Any:
    return v.copy() if isinstance(v, np.ndarray) else v


def record_sequence(vehicle: Vehicle, preset_name: str, N: int, scenario: str, ticks: int,
                    seed: int = 0) -> QpSequence:
    """Fly ``scenario`` for ``ticks`` ticks in lock-step (seed noise) and keep every QP."""
    from sim.lockstep import LockstepConfig, LockstepRun
    from sim.paths import make_path

    cfg = preset(preset_name, horizon=N)
    run = LockstepRun(vehicle, make_path(scenario, None, 1.0), cfg,
                      LockstepConfig(duration_s=ticks * cfg.ts_s, noise="seed", seed=seed))
    qp = run.mpc.qp
    P, A, settings = qp.osqp_problem()
    seq = QpSequence(preset_name, N, scenario, P, A, settings, qp.n_free)

    def record(args: tuple[Any, ...], vectors: tuple[np.ndarray, np.ndarray, np.ndarray],
               sol: condensed.QpSolution) -> None:
        q, lo, hi = vectors
        x = _our_x(qp, sol) if sol.ok else None
        seq.ticks.append(QpTick(q.copy(), lo, hi, tuple(_copy(a) for a in args), x,
                                sol.status, sol.iterations))

    qp.observer = record
    run.run()
    return seq


def _our_x(qp: condensed.CondensedQP, sol: condensed.QpSolution) -> np.ndarray:
    """The QP variable [W, (s)] of a solved tick: W from the per-step U (the first step of each
    block), the slack as reported."""
    starts = np.r_[0, np.cumsum(qp.blocks)[:-1]]
    W = sol.U.reshape(qp.N, qp.nu)[starts].ravel()
    return np.r_[W, sol.slacks] if qp.has_slack else W


# ---- solvers --------------------------------------------------------------------------------
@dataclass
class SolveOut:
    """One solver's answer to one QP."""

    seconds: float
    x: np.ndarray | None
    iterations: int | None
    cpu_seconds: float | None = None  # the thread's CPU time of the same call


class Solver:
    """A solver replaying one sequence, one QP at a time (keeps its own warm start)."""

    name: str = ""

    def solve(self, k: int) -> SolveOut:
        raise NotImplementedError


class OursSolver(Solver):
    """Our controller's ``CondensedQP.solve`` on a fresh controller with the same config, its
    wall-clock limit lifted as in the recording: a solve the limit cut short on a loaded
    machine would start the next from another warm start, and the replay would no longer be
    the recorded sequence."""

    name = OURS

    def __init__(self, seq: QpSequence, vehicle: Vehicle,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        timed = preset(seq.preset, horizon=seq.N)
        cfg = replace(timed, solver=condensed.without_time_limit(timed.solver))
        self.qp = MpcController(vehicle, hover_model(vehicle, cfg.ts_s), cfg).qp
        self.seq, self.clock = seq, clock
        self.osqp_only_s: list[float] = []

    def solve(self, k: int) -> SolveOut:
        c0 = time.thread_time()
        t0 = self.clock()
        sol = self.qp.solve(*self.seq.ticks[k].args)
        dt = self.clock() - t0
        cpu = time.thread_time() - c0
        self.osqp_only_s.append(sol.solve_time_s)
        return SolveOut(dt, _our_x(self.qp, sol) if sol.ok else None, sol.iterations, cpu)


@dataclass
class _Split:
    """``l <= A x <= u`` as simple bounds (rows with a single unit entry) and general rows."""

    box_rows: np.ndarray
    box_var: np.ndarray
    gen_rows: np.ndarray
    A_gen: np.ndarray
    P_full: np.ndarray
    n: int


def _split(seq: QpSequence) -> _Split:
    A = seq.A.toarray()
    nnz = np.count_nonzero(A, axis=1)
    unit = (nnz == 1) & np.isclose(np.abs(A).sum(axis=1), 1.0) & (A.sum(axis=1) > 0)
    box_rows = np.flatnonzero(unit)
    box_var = np.argmax(A[box_rows] != 0, axis=1) if box_rows.size else np.zeros(0, int)
    gen_rows = np.flatnonzero(~unit)
    Pu = seq.P.toarray()
    P_full = Pu + Pu.T - np.diag(np.diag(Pu))
    return _Split(box_rows, box_var, gen_rows, A[gen_rows], P_full, A.shape[1])


def _problem(split: _Split, q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> Any:
    """The qpsolvers Problem of one tick (infinite row sides dropped; free variable bounds
    stay infinite: PIQP fails on +-1e20 stand-ins, the others accept inf)."""
    import qpsolvers

    lb = np.full(split.n, -np.inf)
    ub = np.full(split.n, np.inf)
    np.maximum.at(lb, split.box_var, lo[split.box_rows])
    np.minimum.at(ub, split.box_var, hi[split.box_rows])
    lg, ug = lo[split.gen_rows], hi[split.gen_rows]
    fu, fl = np.isfinite(ug) & (ug < OSQP_INF), np.isfinite(lg) & (lg > -OSQP_INF)
    G = np.vstack([split.A_gen[fu], -split.A_gen[fl]])
    h = np.r_[ug[fu], -lg[fl]]
    return qpsolvers.Problem(split.P_full, q, G, h, None, None, lb, ub)


PEER_OPTIONS: dict[str, dict[str, Any]] = {
    "daqp": {},  # active set: exact up to its primal tolerance (1e-6)
    "proxqp": {"eps_abs": 1e-4, "eps_rel": 1e-4, "backend": "dense"},
    "piqp": {"eps_abs": 1e-4, "eps_rel": 1e-4, "backend": "dense"},
    "clarabel": {"tol_gap_abs": 1e-4, "tol_gap_rel": 1e-4, "tol_feas": 1e-4},
}


class QpsolversSolver(Solver):
    """A peer through ``qpsolvers.solve_problem`` (the Problem is built outside the timing)."""

    def __init__(self, name: str, seq: QpSequence,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.name, self.seq, self.clock = name, seq, clock
        self.split = _split(seq)
        self.options = PEER_OPTIONS.get(name, {})
        self.prev: np.ndarray | None = None

    def solve(self, k: int) -> SolveOut:
        import qpsolvers

        t = self.seq.ticks[k]
        problem = _problem(self.split, t.q, t.l, t.u)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            c0 = time.thread_time()
            t0 = self.clock()
            try:
                sol = qpsolvers.solve_problem(problem, solver=self.name, initvals=self.prev,
                                              **self.options)
            except Exception:  # a peer that raises on a hard QP counts as a failed solve
                return SolveOut(self.clock() - t0, None, None, time.thread_time() - c0)
            dt = self.clock() - t0
            cpu = time.thread_time() - c0
        x = sol.x if sol.found and sol.x is not None and np.all(np.isfinite(sol.x)) else None
        if x is not None:
            self.prev = np.asarray(x, float).copy()
        info = sol.extras.get("info") if isinstance(sol.extras, dict) else None
        iters = getattr(info, "iter", None)
        return SolveOut(dt, x, int(iters) if iters is not None else None, cpu)


class CodegenSolver(Solver):
    """OSQP's generated C code (embedded mode 1: vectors updated per tick, the KKT
    factorisation fixed; rho cannot adapt), built as a Python extension with cmake."""

    name = CODEGEN

    def __init__(self, seq: QpSequence, module: Any,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.seq, self.m, self.clock = seq, module, clock
        self.max_iter = int(seq.settings.get("max_iter", 4000))

    def solve(self, k: int) -> SolveOut:
        t = self.seq.ticks[k]
        q = t.q
        lo = np.clip(t.l, -OSQP_INF, OSQP_INF)
        hi = np.clip(t.u, -OSQP_INF, OSQP_INF)
        c0 = time.thread_time()
        t0 = self.clock()
        self.m.update_data_vec(q=q, l=lo, u=hi)
        x, _y, err, iters, _rt = self.m.solve()
        dt = self.clock() - t0
        cpu = time.thread_time() - c0
        # The binding returns the error flag, not the status: an answer that ran out of
        # iterations, is not finite or violates the rows is not a solution.
        ok = err == 0 and int(iters) < self.max_iter and bool(np.all(np.isfinite(x))) \
            and _violation(self.seq.A, x, t.l, t.u) <= FEASIBILITY_TOL
        return SolveOut(dt, np.asarray(x, float).copy() if ok else None, int(iters), cpu)


def build_codegen(seq: QpSequence, cache_dir: Path) -> Any:
    """Generate and compile OSQP's C code for ``seq``'s QP; return the imported extension.

    Raises ``RuntimeError`` with the reason when it cannot be built here (no compiler, cmake or
    pybind11: the generated CMakeLists would otherwise download pybind11)."""
    for tool in ("cmake", "cc"):
        if shutil.which(tool) is None:
            raise RuntimeError(f"{tool} not found")
    try:
        import pybind11
    except ImportError as exc:
        raise RuntimeError("pybind11 is not installed (pip install pybind11); the generated "
                           "CMakeLists would fetch it from the network") from exc
    digest = hashlib.sha1()
    for arr in (seq.P.data, seq.P.indices, seq.A.data, seq.A.indices):
        digest.update(np.ascontiguousarray(arr).tobytes())
    digest.update(repr(sorted(seq.settings.items())).encode())
    name = f"emosqp_{seq.preset}_{seq.N}_{digest.hexdigest()[:10]}"
    src = Path(cache_dir).resolve() / name
    lib = src / "lib"
    if not any(lib.glob(f"{name}*.so")):
        if src.exists():
            shutil.rmtree(src)
        settings = {k: v for k, v in seq.settings.items() if k != "time_limit"}
        t0 = seq.ticks[0]
        s = osqp.OSQP()
        s.setup(seq.P, t0.q, seq.A, np.clip(t0.l, -OSQP_INF, OSQP_INF),
                np.clip(t0.u, -OSQP_INF, OSQP_INF), **settings)
        s.codegen(str(src), parameters="vectors", extension_name=name, force_rewrite=True,
                  compile=False)
        build = src / "build"
        build.mkdir(parents=True, exist_ok=True)
        args = ["cmake", str(src), f"-DCMAKE_LIBRARY_OUTPUT_DIRECTORY={lib}",
                f"-DPython_EXECUTABLE={sys.executable}", "-DPYBIND11_FINDPYTHON=NEW",
                "-DCMAKE_BUILD_TYPE=Release", "-DOSQP_EMBEDDED_MODE=1",
                "-DFETCHCONTENT_TRY_FIND_PACKAGE_MODE=ALWAYS",
                f"-Dpybind11_DIR={pybind11.get_cmake_dir()}"]
        env = {**os.environ, "CMAKE_BUILD_PARALLEL_LEVEL": "2"}
        for cmd in (args, ["cmake", "--build", "."]):
            r = subprocess.run(cmd, cwd=build, capture_output=True, text=True, env=env,
                               timeout=600, check=False)
            if r.returncode != 0:
                tail = (r.stderr or r.stdout).strip().splitlines()[-3:]
                raise RuntimeError(f"{cmd[0]} {cmd[1]} failed: {' | '.join(tail)}")
    if str(lib) not in sys.path:
        sys.path.insert(0, str(lib))
    return importlib.import_module(name)


# ---- statistics -----------------------------------------------------------------------------
def _stats_ms(seconds: Iterable[float]) -> dict[str, float]:
    a = np.asarray(list(seconds), float) * 1e3
    if a.size == 0:
        return {"p50_ms": 0.0, "p99_ms": 0.0, "max_ms": 0.0}
    return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(np.max(a))}


@dataclass
class _Acc:
    seconds: list[float] = field(default_factory=list)
    cpu_seconds: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    solved: int = 0
    compared: int = 0
    max_du_diff: float = 0.0
    max_du_err: float = 0.0  # against the tight reference
    ours_only_solved: int = 0  # ours solved, the peer did not
    osqp_only_s: list[float] = field(default_factory=list)


def compare(seq: QpSequence, solvers: list[Solver], accs: dict[str, _Acc],
            tick_done: Callable[[], None] = lambda: None) -> None:
    """Replay ``seq`` through ``solvers``, interleaved per QP; accumulate times and the max
    |du difference| of each solver's solution against our recorded one."""
    nU = seq.n_free
    for k, tick in enumerate(seq.ticks):
        for s in solvers:
            out = s.solve(k)
            a = accs[s.name]
            a.seconds.append(out.seconds)
            if out.cpu_seconds is not None:
                a.cpu_seconds.append(out.cpu_seconds)
            if out.iterations is not None:
                a.iterations.append(out.iterations)
            if out.x is not None:
                a.solved += 1
            if tick.x is not None and out.x is not None:
                a.compared += 1
                a.max_du_diff = max(a.max_du_diff,
                                    float(np.max(np.abs(out.x[:nU] - tick.x[:nU]))))
            elif tick.x is not None:
                a.ours_only_solved += 1
            if tick.ref is not None and out.x is not None:
                a.max_du_err = max(a.max_du_err,
                                   float(np.max(np.abs(out.x[:nU] - tick.ref[:nU]))))
        tick_done()
    for s in solvers:
        if isinstance(s, OursSolver):
            accs[s.name].osqp_only_s.extend(s.osqp_only_s)
            s.osqp_only_s.clear()


def run(horizons: Iterable[int] = HORIZONS, presets: Iterable[str] = PRESETS,
        scenarios: Iterable[str] = SCENARIOS, ticks: int = 1000,
        peers: Iterable[str] = PEERS, codegen: bool = True,
        cache_dir: Path | str = Path("out/bench/codegen"), progress: bool = True,
        vehicle: Vehicle | None = None) -> dict[str, Any]:
    """The MPC benchmark: rows per (preset, N, solver), the default's row and the ratios."""
    import qpsolvers
    from tqdm import tqdm

    vehicle = vehicle or load_vehicle()
    horizons, presets, scenarios = tuple(horizons), tuple(presets), tuple(scenarios)
    available = set(qpsolvers.available_solvers)
    peer_names = [p for p in peers if p in available]
    skipped: dict[str, str] = {p: "not installed (qpsolvers.available_solvers)"
                               for p in peers if p not in available}
    default_N = preset("default").horizon
    rows: list[dict[str, Any]] = []
    combos = [(p, n) for p in presets for n in horizons]
    bar = tqdm(total=len(combos) * len(scenarios) * ticks * 2, desc="mpc bench", unit="qp",
               disable=not progress, leave=False, file=sys.stderr)
    with single_threaded_blas():
        for preset_name, N in combos:
            names = [OURS, *peer_names] + ([CODEGEN] if codegen else [])
            accs = {n: _Acc() for n in names}
            seqs: list[QpSequence] = []
            for scen in scenarios:
                bar.set_postfix_str(f"record {preset_name} N={N} {scen}")
                seqs.append(record_sequence(vehicle, preset_name, N, scen, ticks))
                reference_solutions(seqs[-1])
                bar.update(ticks)
            modules: list[Any] | None = None
            if codegen:
                bar.set_postfix_str(f"codegen {preset_name} N={N}")
                try:
                    modules = [build_codegen(s, Path(cache_dir)) for s in seqs]
                except Exception as exc:  # a build problem is reported, not fatal
                    skipped.setdefault(CODEGEN, f"{type(exc).__name__}: {exc}")
                    names.remove(CODEGEN)
                    del accs[CODEGEN]
            for i, seq in enumerate(seqs):
                bar.set_postfix_str(f"solve {preset_name} N={N} {seq.scenario}")
                solvers: list[Solver] = [OursSolver(seq, vehicle)]
                solvers += [QpsolversSolver(p, seq) for p in peer_names]
                if modules is not None:
                    solvers.append(CodegenSolver(seq, modules[i]))
                compare(seq, solvers, accs, tick_done=lambda: bar.update(1))
                bar.update(ticks - len(seq.ticks))
            for name in names:
                a = accs[name]
                row: dict[str, Any] = {
                    "preset": preset_name, "N": N, "solver": name, **_stats_ms(a.seconds),
                    "iters_p50": float(np.median(a.iterations)) if a.iterations else None,
                    "qps": len(a.seconds), "solved": a.solved,
                    "max_du_err_vs_reference": a.max_du_err,
                    "cpu_p50_ms": _stats_ms(a.cpu_seconds)["p50_ms"],
                    "cpu_p99_ms": _stats_ms(a.cpu_seconds)["p99_ms"],
                }
                if name == OURS:
                    osqp_only = _stats_ms(a.osqp_only_s)
                    row["osqp_only_p50_ms"] = osqp_only["p50_ms"]
                    row["osqp_only_p99_ms"] = osqp_only["p99_ms"]
                else:
                    row["compared"] = a.compared
                    row["max_du_diff"] = a.max_du_diff
                    row["unsolved_where_ours_solved"] = a.ours_only_solved
                    row["matches_ours"] = a.max_du_diff <= DU_TOLERANCE
                rows.append(row)
    bar.close()
    default = next((r for r in rows if r["preset"] == "default" and r["N"] == default_N
                    and r["solver"] == OURS), None)
    if default is not None:
        for r in rows:
            r["ratio_to_default"] = {
                "p50": r["p50_ms"] / default["p50_ms"] if default["p50_ms"] > 0 else None,
                "p99": r["p99_ms"] / default["p99_ms"] if default["p99_ms"] > 0 else None}
    out: dict[str, Any] = {
        "mpc": rows,
        "default": ({"preset": "default", "N": default_N, "solver": OURS,
                     "p50_ms": default["p50_ms"], "p99_ms": default["p99_ms"],
                     "max_ms": default["max_ms"], "cpu_p99_ms": default["cpu_p99_ms"]}
                    if default is not None else None),
        "skipped": skipped,
        "du_tolerance": DU_TOLERANCE,
        "ticks_per_scenario": ticks,
        "scenarios": list(scenarios),
    }
    if default is not None:
        same = [r for r in rows if r["preset"] == "default" and r["N"] == default_N
                and r.get("matches_ours", True) and not r.get("unsolved_where_ours_solved")]
        for label in ("p99", "p50"):
            fastest = min(same, key=lambda r, k=label: r[k + "_ms"])  # type: ignore[misc]
            key = "fastest_at_default" + ("" if label == "p99" else "_p50")
            out[key] = {"solver": fastest["solver"], label + "_ms": fastest[label + "_ms"],
                        "default_over_fastest": default[label + "_ms"] / fastest[label + "_ms"]}
    return out


# ---- the whole benchmark (``flightctl bench``) ----------------------------------------------
def run_all(quick: bool = False, progress: bool = True,
            cache_dir: Path | str = Path("out/bench/codegen")) -> dict[str, Any]:
    """MPC rows and the loop benchmark in one result (the ``flightctl bench --json`` schema).

    Full: N in {5, 10, 20, 30}, both presets, line and ellipse for 1000 ticks each; the loop
    over 10 x 1000 ticks on each plant model (motors; ``loop_attitude``: the attitude model
    through the simulated firmware; ``loop_attitude_beacon10``: the same through a 10 Hz GPS
    beacon, a whole mission per block so the route model's refit is in it: 3 x 1300 ticks).
    Quick: N = 10 only, 150 ticks per scenario, the loop over 2 x 200 each (the 10 Hz row
    1 x 1300)."""
    from flightctl.bench import loop as loop_bench

    vehicle = load_vehicle()
    load_before = os.getloadavg()
    mpc = run(horizons=(preset("default").horizon,) if quick else HORIZONS,
              ticks=150 if quick else 1000, cache_dir=cache_dir, progress=progress,
              vehicle=vehicle)
    blocks, per_block = (2, 200) if quick else (10, 1000)
    lp = loop_bench.run(blocks=blocks, ticks_per_block=per_block, progress=progress,
                        vehicle=vehicle)
    att = loop_bench.run(blocks=blocks, ticks_per_block=per_block, progress=progress,
                         vehicle=vehicle, memory=False, plant="attitude")
    gps = loop_bench.run(blocks=1 if quick else 3, ticks_per_block=1300, progress=progress,
                         vehicle=vehicle, memory=False, plant="attitude", beacon_hz=10.0,
                         scenarios=("ellipse",))
    return {**mpc, **lp, "loop_attitude": att, "loop_attitude_beacon10": gps, "quick": quick,
            "load_average": {"before": load_before[0], "after": os.getloadavg()[0],
                             "cores": os.cpu_count()}}


def _load_sentence(la: dict[str, Any]) -> str:
    """The load-average line: whether other work shared the cores while the bench ran
    (1-minute load above the core count, before or after)."""
    text = (f"Load average (1 min) {la['before']:.1f} before, {la['after']:.1f} after, "
            f"on {la['cores']} cores")
    if max(la["before"], la["after"]) > (la["cores"] or 1):
        return text + ": above the core count, other work shared them."
    return text + ": below the core count."


def _f(v: float | None, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def format_report(r: dict[str, Any]) -> str:
    """Markdown tables of a ``run_all`` result."""
    lines = ["MPC per-tick QP compute (same recorded QPs for every solver; ours = vector build + "
             "OSQP update + solve)", "",
             "| preset | N | solver | p50 ms | p99 ms | max ms | CPU p99 ms | iters p50 | solved | "
             "max abs du diff vs ours | max du err vs exact | p50 / default | p99 / default |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in r["mpc"]:
        ratio = row.get("ratio_to_default") or {}
        lines.append(
            f"| {row['preset']} | {row['N']} | {row['solver']} | {_f(row['p50_ms'])} | "
            f"{_f(row['p99_ms'])} | {_f(row['max_ms'], 2)} | {_f(row.get('cpu_p99_ms'))} | "
            f"{_f(row['iters_p50'], 0)} | "
            f"{row['solved']}/{row['qps']} | {_f(row.get('max_du_diff'), 4)} | "
            f"{_f(row['max_du_err_vs_reference'], 4)} | {_f(ratio.get('p50'), 2)} | "
            f"{_f(ratio.get('p99'), 2)} |")
    d = r.get("default")
    if d:
        lines += ["", f"Default: preset default, N = {d['N']}, {d['solver']}: "
                  f"p50 {d['p50_ms']:.3f} ms, p99 {d['p99_ms']:.3f} ms wall (target p99 <= 1.0 "
                  f"ms: {'met' if d['p99_ms'] <= 1.0 else 'NOT met'}), p99 "
                  f"{d['cpu_p99_ms']:.3f} ms on the thread's CPU clock."]
    for key, label in (("fastest_at_default", "p99"), ("fastest_at_default_p50", "p50")):
        fa = r.get(key)
        if fa:
            lines.append(f"Fastest at the default's N by {label} (accurate peers only): "
                         f"{fa['solver']} {fa[label + '_ms']:.3f} ms; ours / fastest = "
                         f"{fa['default_over_fastest']:.2f}.")
    for name, why in (r.get("skipped") or {}).items():
        lines.append(f"Skipped {name}: {why}")
    lines += ["", "Full loop tick (estimators + mission + safety + MPC + setpoint), lock-step "
              "landing missions", "",
              "| plant model | ticks | p50 ms | p99 ms | max ms | CPU p99 ms | overruns (> 10 ms) "
              "| overrun rate | paper's deadline misses | overruns on thread CPU |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for label, run in (("motors (lock-step)", r), ("attitude (firmware, as over the radio)",
                                                   r.get("loop_attitude")),
                       ("attitude, 10 Hz GPS beacon (route model, ellipse)",
                        r.get("loop_attitude_beacon10"))):
        if run and "loop" in run:
            lp = run["loop"]
            lines.append(
                f"| {label} | {run['ticks']} | {lp['p50_ms']:.3f} | {lp['p99_ms']:.3f} | "
                f"{lp['max_ms']:.2f} | {lp['cpu_p99_ms']:.3f} | {run['overruns']} | "
                f"{run['overrun_percent']:.2f} % | {run['paper_deadline_miss_percent']:.2f} % | "
                f"{run['overruns_thread_cpu']} |")
    gps = r.get("loop_attitude_beacon10")
    if gps and gps.get("fix_ticks", {}).get("ticks") and gps.get("other_ticks", {}).get("ticks"):
        fx, ot = gps["fix_ticks"], gps["other_ticks"]
        lines.append(f"\n10 Hz beacon: the {fx['ticks']} ticks that fused a fix p50 "
                     f"{fx['p50_ms']:.3f} / p99 {fx['p99_ms']:.3f} / max {fx['max_ms']:.2f} ms, "
                     f"the other {ot['ticks']} p50 {ot['p50_ms']:.3f} / p99 {ot['p99_ms']:.3f} ms.")
    la = r.get("load_average")
    if la:
        lines.append("\n" + _load_sentence(la))
    mem = r.get("peak_memory_mb")
    if mem:
        lines.append(f"\nPeak memory: tracemalloc {mem['tracemalloc_peak_mb']:.1f} MB over one "
                     f"block, ru_maxrss {mem['ru_maxrss_mb']:.0f} MB.")
    return "\n".join(lines)
