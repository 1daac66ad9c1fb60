"""The Monte Carlo's bookkeeping: Wilson interval, spec hashing, aggregation, the results file
and resume (with a stand-in run function), and the lock-step link's delay/loss/watchdog."""

import json

import numpy as np
import pytest

from flightctl.errors import ConfigError
from flightctl.montecarlo import (
    MCSpec,
    aggregate,
    deterministic,
    failure_reason,
    load_rows,
    run_mc,
    run_sweep,
    sweep_values,
    wilson,
)
from flightctl.types import Command, CommandKind


@pytest.mark.parametrize(("k", "n", "lo", "hi"), [
    (0, 10, 0.0, 0.277533),      # textbook values (e.g. Newcombe 1998, Brown et al. 2001)
    (5, 10, 0.236593, 0.763407),
    (10, 10, 0.722467, 1.0),
    (81, 263, 0.255289, 0.366210),
    (495, 500, 0.976807, 0.995721),
])
def test_wilson_interval_matches_known_values(k, n, lo, hi):
    got = wilson(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-6)


def test_wilson_edges():
    assert wilson(0, 0) == (0.0, 1.0)
    assert wilson(500, 500)[1] == 1.0 and wilson(0, 500)[0] == 0.0
    with pytest.raises(ValueError):
        wilson(3, 2)


def test_sweep_values_include_both_ends():
    v = sweep_values(0.5, 3.0, 0.25)
    assert v[0] == 0.5 and v[-1] == 3.0 and len(v) == 11
    assert sweep_values(1.0, 1.0, 0.5) == [1.0]
    with pytest.raises(ConfigError):
        sweep_values(2.0, 1.0, 0.5)


def test_spec_key_is_stable_and_covers_every_field(tmp_path):
    a = MCSpec(scenario="line", latency_s=0.01, loss=0.02)
    assert a.key() == MCSpec(scenario="line", latency_s=0.01, loss=0.02).key()
    for change in ({"speed_mps": 2.0}, {"wind_mps": 1.0}, {"seed": 1}, {"noise": "none"},
                   {"actuation": "motors"}, {"loss": 0.03}, {"latency_s": 0.02}):
        assert MCSpec(**{**a.describe(), **change}).key() != a.key(), change
    # A path file is hashed by content, not name.
    f = tmp_path / "p.csv"
    f.write_text("t,x,y\n0,0,0\n10,10,0\n")
    k1 = MCSpec(path_file=str(f)).key()
    f.write_text("t,x,y\n0,0,0\n10,20,0\n")
    assert MCSpec(path_file=str(f)).key() != k1
    with pytest.raises(ConfigError):
        MCSpec(loss=1.0)
    with pytest.raises(ConfigError):
        MCSpec(actuation="rotors")


def _row(spec, i, landed, reason=None, t=2.5, off=(0.01, 0.0)):
    return {"spec": spec.key(), "index": i, "seed": spec.seed + i, "landed": landed,
            "final_phase": "LANDED" if landed else "APPROACH", "failed_checks": [],
            "reason": reason, "time_to_land_s": t if landed else None,
            "touchdown_offset_m": list(off), "rel_speed_mps": [0.1, 0.3], "tilt_deg": 1.0,
            "touchdown_source": "ground_truth", "aborts": 0, "ticks": 400,
            "telemetry_lost": 0, "setpoints_lost": 0, "wall_s": 0.5, "cpu_s": 0.4}


def test_aggregate_counts_rates_percentiles_and_failures():
    spec = MCSpec()
    rows = [_row(spec, i, True, t=2.0 + i / 10) for i in range(18)]
    rows += [_row(spec, 18, False, "APPROACH"), _row(spec, 19, False, "LANDED:on_deck")]
    a = aggregate(rows)
    assert a["runs"] == 20 and a["landed"] == 18 and a["success_rate"] == 0.9
    assert a["ci95"] == pytest.approx(list(wilson(18, 20)))
    times = [2.0 + i / 10 for i in range(18)]
    assert a["time_to_land_s"]["p50"] == pytest.approx(float(np.percentile(times, 50)))
    assert a["time_to_land_s"]["p95"] == pytest.approx(float(np.percentile(times, 95)))
    assert a["failures"] == {"APPROACH": 1, "LANDED:on_deck": 1}
    assert a["touchdown_offset_m"]["dx"]["mean"] == pytest.approx(0.01)


def test_failure_reason_names_phase_and_failed_checks():
    assert failure_reason("APPROACH", []) == "APPROACH"
    assert failure_reason("LANDED", ["on_deck", "stayed"]) == "LANDED:on_deck,stayed"


def _fake_run(job):
    """Stand-in for run_one: deterministic in (spec, index), 1 in 5 fails."""
    spec, i = job
    return _row(spec, i, landed=(spec.seed + i) % 5 != 4,
                reason="APPROACH" if (spec.seed + i) % 5 == 4 else None,
                t=2.0 + ((spec.seed + i) * 7 % 10) / 10, off=((i % 7 - 3) / 100, 0.0))


def test_resume_runs_only_the_missing_indices_and_matches_a_fresh_run(tmp_path):
    spec = MCSpec(scenario="ellipse", seed=3)
    calls = []

    def counting(job):
        calls.append(job[1])
        return _fake_run(job)

    first = run_mc(spec, 4, workers=1, out_dir=tmp_path / "a", progress=False, plots=False,
                   run_fn=counting)
    assert first["computed"] == 4 and calls == [0, 1, 2, 3]
    calls.clear()
    second = run_mc(spec, 10, workers=1, out_dir=tmp_path / "a", progress=False, plots=False,
                    run_fn=counting)
    assert calls == [4, 5, 6, 7, 8, 9] and second["computed"] == 6 and second["resumed"] == 4
    fresh = run_mc(spec, 10, workers=1, out_dir=tmp_path / "b", progress=False, plots=False,
                   run_fn=_fake_run)
    keys = ("runs", "landed", "success_rate", "ci95", "time_to_land_s", "failures",
            "touchdown_offset_m")
    assert {k: second[k] for k in keys} == {k: fresh[k] for k in keys}
    # Nothing left to do: no run executes.
    calls.clear()
    run_mc(spec, 10, workers=1, out_dir=tmp_path / "a", progress=False, plots=False,
           run_fn=counting)
    assert calls == []


def test_results_file_keys_by_spec_and_survives_a_cut_line(tmp_path):
    spec = MCSpec()
    other = MCSpec(speed_mps=2.0)
    run_mc(spec, 2, workers=1, out_dir=tmp_path, progress=False, plots=False,
           run_fn=_fake_run)
    results = tmp_path / "results.jsonl"
    with results.open("a") as fh:
        fh.write(json.dumps(_fake_run((spec, 2)))[:40])  # an interrupted write
    rows = load_rows(results)
    assert set(rows) == {(spec.key(), 0), (spec.key(), 1)}
    # Another spec in the same file does not count as done for this one.
    r = run_mc(other, 2, workers=1, out_dir=tmp_path, progress=False, plots=False,
               run_fn=_fake_run)
    assert r["computed"] == 2
    r = run_mc(spec, 3, workers=1, out_dir=tmp_path, progress=False, plots=False,
               run_fn=_fake_run)
    assert r["computed"] == 1 and r["runs"] == 3
    assert len(load_rows(results)) == 5


def test_plots_are_written(tmp_path):
    spec = MCSpec()
    r = run_mc(spec, 12, workers=1, out_dir=tmp_path, progress=False, run_fn=_fake_run)
    assert len(r["plots"]) == 3
    for p in r["plots"]:
        with open(p, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"


def test_deterministic_drops_only_measurements():
    row = _fake_run((MCSpec(), 0))
    d = deterministic(row)
    assert "wall_s" not in d and "cpu_s" not in d and d["seed"] == 0


# ---- the lock-step link ---------------------------------------------------------------

def _plant_io(**cfg):
    from flightctl.vehicle import load_vehicle
    from sim.lockstep_landing import LandingRunConfig, _PlantIO
    from sim.plant import QuadrotorPlant

    plant = QuadrotorPlant(load_vehicle(), 0.001, floor_z_m=0.0)
    return _PlantIO(plant, np.random.default_rng(0), (0.0, 0.0), LandingRunConfig(**cfg))


def _motors(v):
    return Command(CommandKind.MOTORS, motors=(v, v, v, v))


def test_setpoints_arrive_after_the_latency():
    io = _plant_io(latency_s=0.01)
    io.t = 0.0
    io.send(_motors(0.5))
    assert not np.any(io.motors_at(0.0)) and not np.any(io.motors_at(0.009))
    assert np.allclose(io.motors_at(0.010), 0.5)


def test_telemetry_arrives_after_the_latency_with_its_sample_time():
    io = _plant_io(latency_s=0.01)
    io.t = 0.0
    io.sample(0.0)
    assert io.observe() is None
    io.t = 0.01
    obs = io.observe()
    assert obs is not None and obs.sample_t_s == 0.0 and obs.uplink_delay_s == 0.01


def test_lost_setpoints_leave_the_last_one_and_the_watchdog_stops_the_motors():
    io = _plant_io(loss=0.5, watchdog_s=0.05)
    sent = []
    for k in range(40):
        io.t = k * 0.01
        io.send(_motors(0.1 + k / 100))
        sent.append(io.motors_at(io.t)[0])
    assert io.setpoints_lost > 5
    # Every applied value is one that was sent at or before that tick (held when lost).
    assert any(sent[k] == sent[k - 1] for k in range(1, 40))
    io2 = _plant_io(watchdog_s=0.05)
    io2.t = 0.0
    io2.send(_motors(0.6))
    assert np.allclose(io2.motors_at(0.04), 0.6)
    assert not np.any(io2.motors_at(0.051)) and io2.watchdog_stops == 1


def test_lost_telemetry_is_never_delivered():
    io = _plant_io(loss=0.5)
    seqs = []
    for k in range(50):
        io.t = k * 0.01
        io.sample(io.t)
        obs = io.observe()
        seqs.append(obs.seq if obs else 0)
    assert io.telemetry_lost > 5
    assert max(seqs) == 50 - io.telemetry_lost


def test_telemetry_is_sampled_in_phase_to_arrive_on_a_tick():
    from sim.lockstep_landing import _sample_phase

    assert _sample_phase(0.0, 0.01) is None and _sample_phase(0.01, 0.01) is None
    assert _sample_phase(0.001, 0.01) == 9 and _sample_phase(0.005, 0.01) == 5
    assert _sample_phase(0.013, 0.01) == 7   # sampled at +7 ms, arrives 13 ms later on a tick


def _speed_limited(job):
    """Lands when (index % 10) / 10 >= (speed - 1.5): 100 % up to 1.5 m/s, 90 % at 1.6, ..."""
    spec, i = job
    ok = (i % 10) / 10 >= spec.speed_mps - 1.5 - 1e-9
    return _row(spec, i, ok, None if ok else "APPROACH")


def test_sweep_reports_success_against_speed_and_the_90_percent_speed(tmp_path):
    r = run_sweep(MCSpec(), "speed", [1.0, 1.5, 1.6, 1.8, 2.0], 20, workers=1,
                  out_dir=tmp_path, progress=False, run_fn=_speed_limited)
    rates = [p["success_rate"] for p in r["sweep"]]
    assert rates == [1.0, 1.0, 0.9, 0.7, 0.5]
    assert r["max_speed_90_mps"] == 1.6 and r["max_speed_90_contiguous_mps"] == 1.6
    assert r["computed"] == 100 and len(r["plots"]) == 1
    again = run_sweep(MCSpec(), "speed", [1.0, 1.5, 1.6, 1.8, 2.0], 20, workers=1,
                      out_dir=tmp_path, progress=False, plots=False, run_fn=_speed_limited)
    assert again["computed"] == 0 and again["sweep"] == r["sweep"]


def test_the_robustness_grid_covers_27_cells_and_names_the_infeasible_ones():
    from flightctl.montecarlo import MCSpec, grid_specs, thrust_to_weight

    cells = grid_specs(MCSpec(scenario="line", latency_s=0.01, loss=0.02))
    assert len(cells) == 27 and len({c.key() for c in cells}) == 27
    assert {round(c.actuation_delay_s * 1e3) for c in cells} == {10, 23, 35}
    tw = {(c.thrust_scale, c.mass_scale): thrust_to_weight(c) for c in cells}
    assert tw[(1.0, 1.0)] == pytest.approx(1.60, abs=0.01)
    # a 30 % weaker rotor on a 15 % heavier vehicle cannot hover through the firmware
    assert tw[(0.7, 1.15)] < 1.0 < tw[(0.7, 1.0)]
