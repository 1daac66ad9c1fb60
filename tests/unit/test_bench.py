"""``flightctl bench`` as a library: the JSON schema, that the peers solve the same QPs we do, and
that the overrun counter counts. No timing assertions (timing is the benchmark's output)."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from flightctl.bench import loop as loop_bench
from flightctl.bench import mpc as mpc_bench
from flightctl.vehicle import load_vehicle

V = load_vehicle()


@pytest.fixture(scope="module")
def default_seq() -> mpc_bench.QpSequence:
    seq = mpc_bench.record_sequence(V, "default", 10, "ellipse", 60)
    mpc_bench.reference_solutions(seq)
    return seq


def test_recording_keeps_every_qp_and_our_answer(default_seq):
    seq = default_seq
    assert len(seq.ticks) == 60
    assert seq.P.shape[0] == seq.A.shape[1] == seq.n_free + 1  # du blocks and the floor slack
    assert all(t.q.size == seq.P.shape[0] and t.l.size == seq.A.shape[0] for t in seq.ticks)
    assert sum(t.x is not None for t in seq.ticks) >= 58


def test_our_replay_reproduces_the_closed_loop_solutions(default_seq):
    ours = mpc_bench.OursSolver(default_seq, V)
    for k, tick in enumerate(default_seq.ticks):
        out = ours.solve(k)
        if tick.x is not None and out.x is not None:
            np.testing.assert_allclose(out.x, tick.x, atol=1e-9)


@pytest.mark.parametrize("peer", [p for p in mpc_bench.PEERS
                                  if p in __import__("qpsolvers").available_solvers])
def test_each_peer_solves_the_same_qp(default_seq, peer):
    """Tight peer tolerances reach the tight reference (the QP really is the same problem), and
    at the benchmark's tolerances the peer's du is within DU_TOLERANCE of ours."""
    seq = default_seq
    nU = seq.n_free
    tight = {"daqp": {}, "proxqp": {"eps_abs": 1e-9, "eps_rel": 0.0},
             "piqp": {"eps_abs": 1e-9, "eps_rel": 1e-9},
             "clarabel": {"tol_gap_abs": 1e-9, "tol_gap_rel": 1e-9, "tol_feas": 1e-9}}[peer]
    exact = mpc_bench.QpsolversSolver(peer, seq)
    exact.options = {**exact.options, **tight}
    bench = mpc_bench.QpsolversSolver(peer, seq)
    compared = 0
    for k, tick in enumerate(seq.ticks):
        xe, xb = exact.solve(k).x, bench.solve(k).x
        assert xe is not None and xb is not None
        if tick.ref is not None:
            assert np.max(np.abs(xe[:nU] - tick.ref[:nU])) < 1e-3
        if tick.x is not None:
            assert np.max(np.abs(xb[:nU] - tick.x[:nU])) <= mpc_bench.DU_TOLERANCE
            compared += 1
    assert compared >= 58


def test_the_comparison_flags_a_wrong_answer(default_seq):
    class Wrong(mpc_bench.Solver):
        name = "wrong"

        def solve(self, k: int) -> mpc_bench.SolveOut:
            x = default_seq.ticks[k].x
            return mpc_bench.SolveOut(1e-6, None if x is None else x + 0.01, 1)

    accs = {"wrong": mpc_bench._Acc()}
    mpc_bench.compare(default_seq, [Wrong()], accs)
    assert accs["wrong"].max_du_diff == pytest.approx(0.01)
    assert accs["wrong"].max_du_diff > 0.5 * mpc_bench.DU_TOLERANCE


def test_tiny_bench_run_has_the_json_schema():
    mpc = mpc_bench.run(horizons=(5, 10), presets=("default", "paper"), scenarios=("line",),
                        ticks=8, peers=("daqp",), codegen=False, progress=False, vehicle=V)
    lp = loop_bench.run(blocks=1, ticks_per_block=5, memory=True, progress=False, vehicle=V)
    r = json.loads(json.dumps({**mpc, **lp}))
    assert set(r) >= {"mpc", "loop", "overruns", "ticks", "default"}
    assert len(r["mpc"]) == 2 * 2 * 2  # presets x N x {osqp, daqp}
    for row in r["mpc"]:
        assert set(row) >= {"preset", "N", "solver", "p50_ms", "p99_ms", "max_ms", "iters_p50"}
        assert row["preset"] in ("default", "paper") and row["N"] in (5, 10)
        assert row["p50_ms"] <= row["p99_ms"] <= row["max_ms"]
    assert {r_["solver"] for r_ in r["mpc"]} == {"osqp", "daqp"}
    assert set(r["loop"]) >= {"p50_ms", "p99_ms"}
    assert r["ticks"] == 5 and isinstance(r["overruns"], int)
    assert r["default"]["N"] == 10 and r["default"]["solver"] == "osqp"
    assert r["default"]["p99_ms"] > 0
    assert r["peak_memory_mb"]["ru_maxrss_mb"] > 0
    assert r["mpc"][0]["ratio_to_default"]["p99"] is not None


def test_format_report_prints_the_tables():
    mpc = mpc_bench.run(horizons=(10,), presets=("default",), scenarios=("line",), ticks=4,
                        peers=(), codegen=False, progress=False, vehicle=V)
    lp = loop_bench.run(blocks=1, ticks_per_block=3, memory=False, progress=False, vehicle=V)
    att = loop_bench.run(blocks=1, ticks_per_block=3, memory=False, progress=False, vehicle=V,
                         plant="attitude")
    text = mpc_bench.format_report({**mpc, **lp, "loop_attitude": att})
    assert "| default | 10 | osqp |" in text and "0.71 %" in text
    assert "| motors (lock-step) | 3 |" in text
    assert "| attitude (firmware, as over the radio) | 3 |" in text


def test_the_attitude_loop_bench_times_the_attitude_mpc_ticks(monkeypatch):
    # The attitude row must time the attitude-model MPC (the loop flown over the radio), not
    # the motor-model one: every timed MPC tick is an AttitudeMpc step.
    from flightctl.control.attitude_mpc import AttitudeMpc

    steps = []
    inner = AttitudeMpc.step
    monkeypatch.setattr(AttitudeMpc, "step",
                        lambda self, *a, **k: steps.append(1) or inner(self, *a, **k))
    r = loop_bench.run(blocks=1, ticks_per_block=120, memory=False, progress=False, vehicle=V,
                       plant="attitude", scenarios=("ellipse",))
    assert r["plant"] == "attitude" and r["ticks"] == 120
    assert r["mpc_ticks"] > 0 and len(steps) >= r["mpc_ticks"]
    steps.clear()
    loop_bench.run(blocks=1, ticks_per_block=20, memory=False, progress=False, vehicle=V)
    assert not steps   # the motor row never steps the attitude MPC


@pytest.mark.slow
def test_the_10hz_beacon_row_times_the_route_models_fix_ticks_apart(monkeypatch):
    # The GPS-beacon row must fly the route model in front of the turn UKF and learn the route
    # within its mission-long block (its refit is what that path's fix ticks carry), with
    # about one tick in ten fusing a fix, reported apart from the others.
    from flightctl.estimation.route import RoutePredictor

    learned = []
    inner = RoutePredictor.update

    def update(self, *a, **k):
        fused = inner(self, *a, **k)
        learned.append(self.model is not None)
        return fused

    monkeypatch.setattr(RoutePredictor, "update", update)
    r = loop_bench.run(blocks=1, ticks_per_block=1300, memory=False, progress=False, vehicle=V,
                       plant="attitude", beacon_hz=10.0, scenarios=("ellipse",))
    assert r["beacon_hz"] == 10.0 and r["ticks"] == 1300
    assert any(learned), "the route was never learned within the block"
    fix, other = r["fix_ticks"], r["other_ticks"]
    assert fix["ticks"] + other["ticks"] == 1300
    assert 100 <= fix["ticks"] <= 140 and len(learned) >= fix["ticks"]
    text = mpc_bench.format_report({"mpc": [], "loop_attitude_beacon10": r})
    assert "| attitude, 10 Hz GPS beacon (route model, ellipse) | 1300 |" in text
    assert f"the {fix['ticks']} ticks that fused a fix" in text


def test_an_unknown_bench_plant_is_named():
    with pytest.raises(ValueError, match="'rotors'"):
        loop_bench.run_block(V, 3, seed=0, scenario="line", plant="rotors")


@pytest.mark.parametrize("before, after, says", [
    (0.7, 0.8, "below the core count"), (2.5, 1.0, "above the core count")])
def test_the_load_line_says_above_the_cores_only_when_it_was(before, after, says):
    text = mpc_bench._load_sentence({"before": before, "after": after, "cores": 2})
    assert text.endswith(says + ("." if says.startswith("below") else ", other work shared them."))


def test_overrun_counter_counts_a_tick_over_budget():
    # A fake clock: every call advances 1 ms, except that the 3rd tick's end reads +25 ms.
    calls = itertools.count()

    def clock() -> float:
        n = next(calls)
        return n * 1e-3 + (0.025 if n >= 5 else 0.0)  # call 5 = the end of tick 3

    r = loop_bench.run(blocks=1, ticks_per_block=6, clock=clock, memory=False, progress=False,
                       vehicle=V)
    assert r["ticks"] == 6 and r["overruns"] == 1 and r["overruns_per_block"] == [1]
    assert loop_bench.count_overruns([0.001, 0.0101, 0.0099], budget_s=0.01) == 1
    assert loop_bench.count_overruns([0.003], budget_s=0.002) == 1


def test_codegen_skip_is_reported_not_raised(monkeypatch, tmp_path):
    def fail(seq, cache_dir):
        raise RuntimeError("no compiler here")

    monkeypatch.setattr(mpc_bench, "build_codegen", fail)
    r = mpc_bench.run(horizons=(10,), presets=("default",), scenarios=("line",), ticks=3,
                      peers=(), codegen=True, cache_dir=tmp_path, progress=False, vehicle=V)
    assert "no compiler here" in r["skipped"]["osqp-codegen"]
    assert {row["solver"] for row in r["mpc"]} == {"osqp"}
