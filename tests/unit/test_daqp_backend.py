"""The MPC's second QP backend, DAQP: the same QPs as OSQP, solved to the optimum, a failed
solve never applied, and selectable from a flight config and the command line."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import osqp
import pytest

from flightctl.bench.mpc import record_sequence
from flightctl.control.condensed import SolverSettings
from flightctl.control.config import preset
from flightctl.control.daqp_qp import DaqpQP
from flightctl.errors import ConfigError
from flightctl.flightconfig import FlightConfig
from flightctl.vehicle import load_vehicle
from sim.lockstep import LockstepConfig, LockstepRun
from sim.paths import make_path

V = load_vehicle()


def _exact(P, A, q, lo, hi) -> np.ndarray:
    """A reference optimum: OSQP at eps 1e-10 with polishing."""
    s = osqp.OSQP()
    s.setup(P, q, A, np.maximum(lo, -1e30), np.minimum(hi, 1e30), eps_abs=1e-10,
            eps_rel=1e-10, max_iter=200_000, polishing=True, verbose=False)
    res = s.solve(raise_error=False)
    assert str(res.info.status) == "solved", res.info.status
    return np.asarray(res.x)


def test_daqp_solves_the_flight_qps_to_the_optimum():
    seq = record_sequence(V, "default", 10, "ellipse", 80, seed=3)
    dense_P, dense_A = seq.P.toarray(), seq.A.toarray()
    P_full = np.triu(dense_P) + np.triu(dense_P, 1).T
    n_free = seq.n_free
    n_rows, n_var = dense_A.shape
    simple = np.r_[np.arange(n_free), np.arange(n_rows - (n_var - n_free), n_rows)]
    qp = DaqpQP(P_full, dense_A, simple, 1.0, 400)
    du_max = np.max(np.abs(seq.ticks[0].u[:n_free]))
    worst_daqp = worst_osqp = 0.0
    for tick in seq.ticks[::4]:
        ok, status, _, x = qp.solve(tick.q, tick.l, tick.u)
        assert ok and status == "solved" and x is not None
        ref = _exact(seq.P, seq.A, tick.q, tick.l, tick.u)
        worst_daqp = max(worst_daqp, float(np.max(np.abs(x - ref)[:n_free])))
        if tick.x is not None:
            worst_osqp = max(worst_osqp, float(np.max(np.abs(tick.x - ref)[:n_free])))
    assert worst_daqp <= 1e-4 * du_max                    # the optimum
    assert worst_osqp > 10 * worst_daqp                   # what OSQP at eps 1e-4 leaves


def test_an_infeasible_qp_is_a_failed_solve_never_applied():
    P = np.eye(2)
    A = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    qp = DaqpQP(P, A, np.array([0, 1]), 1.0, 400)
    ok, status, _, _ = qp.solve(np.zeros(2), np.array([-1.0, -1.0, 5.0]),
                                np.array([1.0, 1.0, 6.0]))       # x1 + x2 >= 5 in a unit box
    assert not ok and status == "primal_infeasible"


def test_the_lockstep_flight_on_daqp_tracks_as_well_and_never_fails():
    cfg = preset("default")
    runs = {}
    for backend in ("osqp", "daqp"):
        c = replace(cfg, solver=replace(cfg.solver, backend=backend))
        metrics, _ = LockstepRun(V, make_path("ellipse", None, 1.0), c,
                                 LockstepConfig(duration_s=4.0)).run()
        runs[backend] = metrics
    assert runs["daqp"]["failed_solves"] == 0
    assert runs["daqp"]["rms_error_m"] <= runs["osqp"]["rms_error_m"] + 1e-3


def test_the_backend_is_checked_and_set_on_both_mpcs():
    with pytest.raises(ConfigError, match="QP solver must be one of osqp, daqp"):
        SolverSettings(backend="quadprog")
    cfg = FlightConfig().with_qp_solver("daqp")
    assert cfg.mpc.solver.backend == "daqp" and cfg.attitude_mpc.solver.backend == "daqp"
    assert cfg.attitude_mpc.solver.adaptive_rho_interval == \
        FlightConfig().attitude_mpc.solver.adaptive_rho_interval      # the rest kept


def test_the_command_line_and_a_config_file_choose_it(tmp_path, capsys):
    import json

    from flightctl.cli import main

    assert main(["sim", "--scenario", "line", "--duration", "2", "--qp-solver", "daqp",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["failed_solves"] == 0 and not out["diverged"]
    bad = tmp_path / "bad.toml"
    bad.write_text('[mpc.solver]\nbackend = "quadprog"\n')
    assert main(["demo", "--config", str(bad), "--no-plots", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "quadprog" in err[0] and str(bad) in err[0], err
