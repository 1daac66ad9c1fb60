"""The landing Monte Carlo on real lock-step runs: same seed, same result (in-process, a process
pool, a real local Dask cluster); resume; and the link impairments and wind actually reaching
the plant."""

from dataclasses import replace

import numpy as np
import pytest

from flightctl.flightconfig import FlightConfig
from flightctl.montecarlo import MCSpec, deterministic, load_rows, run_mc, run_one
from flightctl.vehicle import load_vehicle
from sim.lockstep_landing import LandingRunConfig, run_landing, run_landing_firmware
from sim.paths import make_path

V = load_vehicle()
# Motor path (fast, ~0.5 s a run) with setpoint/telemetry loss and wind.
FAST = MCSpec(scenario="line", actuation="motors", loss=0.02, wind_mps=1.0, seed=40)
# The default path (through the simulated firmware) with every impairment.
FULL = MCSpec(scenario="line", latency_s=0.01, loss=0.02, wind_mps=1.0, seed=7)


def test_same_seed_same_rows_in_process_and_in_a_pool(tmp_path):
    a = run_mc(FAST, 2, workers=1, out_dir=tmp_path / "a", progress=False, plots=False)
    b = run_mc(FAST, 2, workers=2, out_dir=tmp_path / "b", progress=False, plots=False)
    ra = load_rows(tmp_path / "a" / "results.jsonl")
    rb = load_rows(tmp_path / "b" / "results.jsonl")
    assert ra.keys() == rb.keys() and len(ra) == 2
    assert all(deterministic(ra[k]) == deterministic(rb[k]) for k in ra)
    assert a["landed"] == b["landed"] and a["time_to_land_s"] == b["time_to_land_s"]
    # A different base seed is a different set of runs.
    other = run_one((replace(FAST, seed=41), 0))
    assert other["seed"] == 41 and deterministic(other) != deterministic(ra[(FAST.key(), 0)])


def test_resume_executes_only_new_runs_and_equals_a_fresh_run(tmp_path):
    part = run_mc(FAST, 1, workers=1, out_dir=tmp_path / "r", progress=False, plots=False)
    assert part["computed"] == 1
    full = run_mc(FAST, 3, workers=1, out_dir=tmp_path / "r", progress=False, plots=False)
    assert full["computed"] == 2 and full["resumed"] == 1
    lines = (tmp_path / "r" / "results.jsonl").read_text().splitlines()
    assert len(lines) == 3
    fresh = run_mc(FAST, 3, workers=2, out_dir=tmp_path / "f", progress=False, plots=False)
    keys = ("runs", "landed", "success_rate", "ci95", "time_to_land_s", "failures",
            "touchdown_offset_m", "rel_speed_mps")
    assert {k: full[k] for k in keys} == {k: fresh[k] for k in keys}


@pytest.fixture(scope="module")
def dask_address():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, processes=True, host="127.0.0.1",
                                  threads_per_worker=1, dashboard_address=None) as cluster:
        yield cluster.scheduler_address


def test_a_real_local_dask_cluster_gives_the_local_backends_rows(tmp_path, dask_address):
    d = run_mc(FULL, 2, workers=2, backend="dask", address=dask_address,
               out_dir=tmp_path / "dask", progress=False, plots=False)
    loc = run_mc(FULL, 2, workers=2, out_dir=tmp_path / "local", progress=False, plots=False)
    rd = load_rows(tmp_path / "dask" / "results.jsonl")
    rl = load_rows(tmp_path / "local" / "results.jsonl")
    assert rd.keys() == rl.keys() and len(rd) == 2
    assert all(deterministic(rd[k]) == deterministic(rl[k]) for k in rd)
    assert d["computed"] == 2 and d["landed"] == loc["landed"]
    # The impairments were in play on the workers.
    assert sum(r["setpoints_lost"] + r["telemetry_lost"] for r in rd.values()) > 0


def test_tune_on_the_dask_cluster_equals_local_processes(tmp_path, dask_address):
    from sim.tune import run_tune

    grid = {"q1": (100.0, 200.0, 2), "q2": (0.0, 1.0, 1), "steps": 40, "progress": False}
    d = run_tune(out_dir=tmp_path / "dask", backend="dask", address=dask_address, **grid)
    loc = run_tune(out_dir=tmp_path / "local", workers=2, **grid)
    assert d["computed"] == 2 and d["best"] == loc["best"]
    read = lambda p: sorted((p / "results.jsonl").read_text().splitlines())  # noqa: E731
    assert read(tmp_path / "dask") == read(tmp_path / "local")


# ---- the impairments reach the plant ------------------------------------------------------

def _motor_run(duration=1.5, **kw):
    log: list = []
    s = run_landing(V, make_path("line", speed_mps=1.0), FlightConfig(),
                    LandingRunConfig(noise="seed", seed=3, duration_s=duration, **kw), log)
    t = np.array([e[0] for e in log])
    u = np.array([e[1] for e in log])
    f = np.array([e[2] for e in log])
    return s, t, u, f


def test_latency_delays_the_setpoints_reaching_the_plant():
    _, t0, u0, _ = _motor_run(0.3)
    _, t1, u1, _ = _motor_run(0.3, latency_s=0.02)
    first0 = t0[np.argmax(np.any(u0 > 0, axis=1))]
    first1 = t1[np.argmax(np.any(u1 > 0, axis=1))]
    # Telemetry 20 ms late (takeoff waits for it) and the setpoint 20 ms more on the way.
    assert first1 - first0 >= 0.02 - 1e-9
    assert not np.array_equal(u0, u1)


def test_loss_holds_the_last_setpoint_on_the_plant():
    _s0, _, u0, _ = _motor_run(1.0)
    s1, _, u1, _ = _motor_run(1.0, loss=0.3)
    per_tick = lambda u: u[::10]  # noqa: E731 - one setpoint per 10 ms tick
    held = lambda u: int(np.sum(np.all(np.diff(per_tick(u)[10:], axis=0) == 0, axis=1)))  # noqa: E731
    assert s1["impairments"]["setpoints_lost"] > 10 and s1["impairments"]["telemetry_lost"] > 10
    assert held(u1) >= s1["impairments"]["setpoints_lost"] // 2 > held(u0)


def test_wind_pushes_the_plant_through_drag():
    _, _, u0, f0 = _motor_run(1.5)
    _s1, _, u1, f1 = _motor_run(1.5, wind_mps=3.0)
    assert not np.any(f0)
    mag = np.linalg.norm(f1[:, :2], axis=1)
    # 3 m/s on ~6e-3 N s/m of rotor drag: about 0.02 N (gusts add +-30 %).
    assert 0.008 < float(np.median(mag)) < 0.04
    assert not np.array_equal(u0, u1)
    # Seeded: the same seed gives the same wind; another seed another one.
    _, _, _, f2 = _motor_run(1.5, wind_mps=3.0)
    assert np.array_equal(f1, f2)


def test_firmware_path_gets_the_impairments_too():
    def run(**kw):
        log: list = []
        s = run_landing_firmware(V, "line", FlightConfig(),
                                 LandingRunConfig(noise="seed", seed=2, duration_s=1.5, **kw),
                                 1.0, None, log)
        return s, np.array([e[1] for e in log]), np.array([e[2] for e in log])

    _s0, u0, f0 = run()
    s1, u1, f1 = run(latency_s=0.01, loss=0.05, wind_mps=2.0)
    assert s1["impairments"]["setpoints_lost"] > 0 and s1["impairments"]["telemetry_lost"] > 0
    assert not np.any(f0) and np.any(f1)
    assert not np.array_equal(u0, u1)
