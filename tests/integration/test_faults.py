"""Fault scenarios through the real runner: the SITL world and the ground station as separate
processes, real cflib over udp:// and the real pymavlink bridge on 127.0.0.1. A representative
subset of ``flightctl faults``; outcomes are asserted, timings only where the issue bounds them
(corrupt telemetry detected within 100 ms) or the firmware defines them (the watchdog)."""

from __future__ import annotations

from pathlib import Path

from flightctl.faults.runner import Run, run_scenario
from flightctl.faults.scenarios import DETECT_S, by_name
from flightctl.flightlog.recorder import read_log


def fly(name: str, tmp_path: Path) -> tuple[Run, bool, str]:
    (sc,) = by_name([name])
    run = run_scenario(sc.name, tmp_path, sc.world_args, sc.actions, sc.compute, sc.settle_s,
                       sc.max_duration_s)
    ok, observed = sc.judge(run)
    return run, ok, observed


def test_forged_future_timestamp_stream_is_rejected_and_the_drone_still_lands(tmp_path):
    run, ok, observed = fly("beacon_future", tmp_path)
    assert ok, observed
    assert run.bridge["rejected"]["bad_signature"] > 10
    assert [e for e in run.kinds("beacon_rejected") if e["reason"] == "bad_signature"]
    assert {e["sysid"] for e in run.kinds("beacon_source")} == {42}
    assert not [r for r in run.reasons() if r.startswith("platform_stale")]
    assert run.landed_on_deck and run.report["rogue_beacons"][0]["frames"] > 10


def test_nan_telemetry_is_detected_within_100_ms_and_the_drone_lands_in_place(tmp_path):
    run, ok, observed = fly("telemetry_nan", tmp_path)
    assert ok, observed
    t0 = run.fired_t
    assert t0 is not None
    t = run.first(("telemetry_nonfinite", "telemetry_frozen"), t0)
    assert t is not None and t - t0 <= DETECT_S
    assert "LAND_IN_PLACE" in run.phases and run.final_phase == "LANDED"
    assert not run.locks()


def test_injected_solver_failures_fall_back_hold_then_land_and_the_loop_runs_on(tmp_path):
    run, ok, observed = fly("compute_solver_failures", tmp_path)
    assert ok, observed
    assert run.summary["mpc_failed_solves"] >= 20
    reasons = run.reasons()
    assert "solver_failures_3" in reasons and "solver_failures_20" in reasons
    assert not run.kinds("stage_exception")
    assert run.final_phase == "LANDED" and not run.locks()


def test_1s_radio_outage_in_descent_holds_recovers_telemetry_and_lands(tmp_path):
    run, ok, observed = fly("radio_outage_1s_descent", tmp_path)
    assert ok, observed
    assert "telemetry_stale_100ms" in run.reasons(run.fired_t or 0.0)
    # The firmware drops its log blocks after 1 s of silence: the link re-creates them.
    assert run.result is not None and run.result["last_state_rx_s"] > (run.fired_t or 0) + 1.0
    assert run.final_phase == "LANDED"
    assert not run.locked_by_us() and run.estop is None


def test_kill_9_of_the_ground_station_leaves_the_firmware_watchdog_and_a_readable_log(tmp_path):
    run, ok, observed = fly("kill_9_ground_station", tmp_path)
    assert ok, observed
    assert run.returncode == -9 and run.result is None
    states = [s for _, s in run.supervisor_history]
    assert "WARNING_LEVEL_OUT" in states and "LOCKED" in states
    _, cols = read_log(run.log_path)
    assert len(cols["t"]) > 50
