"""A lock-step result depends only on its seed: the same run, once as the machine is and once
beside two processes that keep every core busy, gives the same numbers to the bit (OSQP's
wall-clock limit is lifted in lock-step: flightctl.control.condensed.without_time_limit)."""

import json
import subprocess
import sys
from contextlib import contextmanager

import numpy as np

from flightctl.control.config import preset
from flightctl.flightconfig import FlightConfig
from flightctl.vehicle import load_vehicle
from sim.lockstep import LockstepConfig, LockstepRun
from sim.lockstep_landing import LandingRunConfig, run_landing_firmware
from sim.paths import make_path

V = load_vehicle()
TIMING = ("solve_ms", "compute_ms", "compute_wall_ms", "overruns_wall", "tick_ms",
          "tick_cpu_ms", "pre_tick_ms", "lateness_ms", "overruns", "late_ticks")


@contextmanager
def cpu_load(processes: int = 2):
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(processes)]
    try:
        yield
    finally:
        for h in hogs:
            h.kill()
            h.wait()


def _tracking() -> tuple[str, dict[str, np.ndarray]]:
    run = LockstepRun(V, make_path("ellipse"), preset("default", horizon=20),
                      LockstepConfig(duration_s=3.0, noise="seed", seed=5,
                                     force_failures_at=(150, 151)))
    metrics, trace = run.run()
    kept = {k: v for k, v in metrics.items() if k not in TIMING}
    return json.dumps(kept, sort_keys=True, default=str), trace.arrays()


def _landing() -> str:
    s = run_landing_firmware(V, "ellipse", FlightConfig(),
                             LandingRunConfig(noise="seed", seed=3, latency_s=0.01, loss=0.02))
    return json.dumps({k: v for k, v in s.items() if k not in TIMING}, sort_keys=True,
                      default=str)


def test_lockstep_results_are_the_same_on_a_loaded_machine():
    quiet_m, quiet_t = _tracking()
    quiet_land = _landing()
    with cpu_load():
        busy_m, busy_t = _tracking()
        busy_land = _landing()
    assert json.loads(quiet_m)["failed_solves"] == 2     # the forced ones, no timed-out one
    assert busy_m == quiet_m
    assert quiet_t.keys() == busy_t.keys()
    for k in quiet_t:
        if not k.endswith("_ms"):   # the per-tick timings are measurements, not results
            same = np.array_equal(quiet_t[k], busy_t[k], equal_nan=quiet_t[k].dtype.kind == "f")
            assert same, k
    assert busy_land == quiet_land and json.loads(quiet_land)["landed"]
