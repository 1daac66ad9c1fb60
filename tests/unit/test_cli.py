import json

import numpy as np

from flightctl.cli import main


def test_model_json_has_the_documented_fields(capsys):
    assert main(["model", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["trim_u"]) == 4
    assert np.array(out["Ad"]).shape == (12, 12) and np.array(out["Bd"]).shape == (12, 4)
    assert len(out["eigenvalues"]) == 12 and out["controllability_rank"] == 12
    rows = {r["row"]: r for r in out["paper_comparison"]}
    assert rows["vz"]["agrees"] and not rows["p"]["agrees"] and rows["p"]["note"]


def test_bad_vehicle_file_exits_nonzero_naming_the_key(tmp_path, capsys):
    f = tmp_path / "v.toml"
    f.write_text("[vehicle]\nname = 'x'\nmass_kg = -1\ngravity_mps2 = 9.81\n")
    assert main(["model", "--vehicle", str(f)]) == 2
    err = capsys.readouterr().err
    assert "vehicle.mass_kg" in err and str(f) in err


def test_bad_path_file_and_unknown_scenario_exit_nonzero(tmp_path, capsys):
    f = tmp_path / "p.csv"
    f.write_text("t,x,y\n0,0,0\n1,nan,0\n")
    assert main(["sim", "--path", str(f), "--duration", "1"]) == 2
    assert "NaN" in capsys.readouterr().err
    assert main(["sim", "--scenario", "spiral", "--duration", "1"]) == 2
    assert "invalid choice: 'spiral'" in capsys.readouterr().err


def test_speed_beside_a_path_file_is_refused_not_ignored(tmp_path, capsys):
    # A path file moves at its own timestamps: --speed (or a speed sweep) with it would be
    # silently ignored, so every CLI that takes both refuses it and says why.
    from flightctl.montecarlo import MCSpec
    from sim.__main__ import main as world_main
    from sim.beacon import main as beacon_main

    f = tmp_path / "p.csv"
    f.write_text("t,x,y\n0,0,0\n1,1,0\n2,2,0\n")
    assert main(["sim", "--path", str(f), "--speed", "2", "--duration", "1"]) == 2
    assert f"--speed 2 does not apply with --path {f}" in capsys.readouterr().err
    assert main(["mc", "--path", str(f), "--speed", "2", "--runs", "1"]) == 2
    assert "--speed 2 does not apply" in capsys.readouterr().err
    assert main(["mc", "--path", str(f), "--sweep", "speed=0.5:1:0.5", "--runs", "1"]) == 2
    assert "--sweep speed does not apply" in capsys.readouterr().err
    assert world_main(["--path", str(f), "--speed", "2", "--port", "0"]) == 2
    assert "--speed 2 does not apply" in capsys.readouterr().err
    assert beacon_main(["--to", "127.0.0.1:9", "--insecure", "--path", str(f),
                        "--speed", "2"]) == 2
    assert "--speed 2 does not apply" in capsys.readouterr().err
    assert main(["sim", "--path", str(f), "--duration", "1", "--json"]) == 0   # no --speed
    capsys.readouterr()
    assert MCSpec(scenario="file", path_file=str(f)).label == "p.csv (its own timing)"
    assert MCSpec(scenario="line", speed_mps=2.0).label == "line 2 m/s"


def test_sim_json_plots_and_log(tmp_path, capsys):
    code = main(["sim", "--scenario", "line", "--duration", "3", "--json",
                 "--plot", str(tmp_path / "plots"), "--log", str(tmp_path / "run.mcap")])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("converged_s", "min_error_m", "t_min_error_s", "rms_error_m", "final_error_m",
                "diverged", "solve_ms", "overruns", "failed_solves", "steps"):
        assert key in out
    assert out["steps"] == 300 and set(out["solve_ms"]) == {"p50", "p99", "max"}
    names = {p.name for p in (tmp_path / "plots").iterdir()}
    assert {"path.png", "control.png", "position_error.png", "velocity_error.png",
            "compute_time.png"} <= names
    from flightctl.flightlog.recorder import read_log

    header, cols = read_log(tmp_path / "run.mcap")
    assert header["mode"] == "lockstep" and header["scenario"] == "line"
    assert len(cols["t"]) == 300 and set(cols["phase"]) == {"TRACK"}
    # the plant's truth and the controller's estimate are separate columns
    assert abs(cols["truth_x"][0] - cols["target_x"][0] + 1.1) < 1e-6
    assert np.all(np.isfinite(cols["est_x"])) and np.all(np.isfinite(cols["u1"]))


def test_tune_sweeps_and_resumes(tmp_path, capsys):
    args = ["tune", "--q1", "50:200:2", "--q2", "0:1:2", "--steps", "30", "--workers", "1",
            "--out", str(tmp_path), "--json"]
    assert main(args) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["computed"] == 4 and first["resumed"] == 0
    assert (tmp_path / "tune_mse.png").exists() and (tmp_path / "tune_final.png").exists()
    assert main(args) == 0
    second = json.loads(capsys.readouterr().out)
    assert second["computed"] == 0 and second["resumed"] == 4
    assert second["best"] == first["best"]


LANDING_SUMMARY = {"landed": True, "final_phase": "LANDED", "touchdown_offset_m": None,
                   "landing_checks": None, "time_to_land_s": None, "phases": [], "aborts": 0,
                   "safety_events": [], "tick_ms": {"p50": 1.0, "p99": 2.0, "max": 3.0},
                   "overruns": 0}


def test_the_landing_summary_says_how_the_loop_thread_was_scheduled(capsys):
    from flightctl.cli import _print_landing

    _print_landing({**LANDING_SUMMARY, "realtime_priority": {"applied": True, "priority": 10,
                                                  "reason": ""}})
    assert "loop thread: SCHED_FIFO priority 10" in capsys.readouterr().out
    _print_landing({**LANDING_SUMMARY, "realtime_priority": {
        "applied": False, "priority": 10, "reason": "SCHED_FIFO refused: Operation not permitted"}})
    assert "normal scheduling (SCHED_FIFO refused: Operation not permitted)" in \
        capsys.readouterr().out
    _print_landing({**LANDING_SUMMARY, "sitl": {"scheduling": "SCHED_FIFO 5"},
                    "realtime_priority": {"applied": True, "priority": 10, "reason": "",
                                          "companions": {"applied": True, "priority": 5,
                                                         "reason": ""}}})
    assert "loop thread: SCHED_FIFO priority 10; link and beacon threads: SCHED_FIFO " \
        "priority 5; world: SCHED_FIFO 5" in capsys.readouterr().out


def test_the_landing_summary_prints_the_collector_pauses_of_the_loop_and_the_world(capsys):
    from flightctl.cli import _print_landing

    _print_landing({**LANDING_SUMMARY, "gc": {"collections": 12, "total_ms": 3.1, "max_ms": 1.26},
                    "sitl": {"gc": {"collections": 5, "total_ms": 0.2, "max_ms": 0.05}}})
    assert "garbage collector (startup objects frozen): 12 collections, worst pause 1.3 ms; " \
        "world 5, worst 0.1 ms" in capsys.readouterr().out


def test_the_landing_summary_prints_the_link_round_trip(capsys):
    from flightctl.cli import _print_landing

    _print_landing({**LANDING_SUMMARY, "link": {"pings": 120, "round_trip_ms": {
        "p50": 26.4, "p95": 213.5, "max": 586.8}}})
    assert "link round trip p50 26.4 ms, p95 213.5 ms, max 586.8 ms (120 pings)" in \
        capsys.readouterr().out
    _print_landing({**LANDING_SUMMARY, "link": {"pings": 0, "round_trip_ms": {
        "p50": None, "p95": None, "max": None}}})   # no ping answered: no line, no crash
    assert "round trip" not in capsys.readouterr().out


def test_vehicle_errors_and_firmware_choices_are_refused_with_one_line(tmp_path, capsys,
                                                                       monkeypatch):
    monkeypatch.delenv("CFFIRMWARE_PATH", raising=False)
    out = tmp_path / "mc"
    cases = [
        (["mc", "--runs", "1", "--mass-scale", "5", "--out", str(out)], "--mass-scale must be"),
        (["mc", "--runs", "1", "--thrust-scale", "0.1", "--out", str(out)],
         "--thrust-scale must be"),
        (["mc", "--runs", "1", "--actuation", "motors", "--mass-scale", "1.1", "--out",
          str(out)], "--mass-scale needs --actuation attitude"),
        (["mc", "--runs", "1", "--actuation-delay-ms", "900", "--out", str(out)],
         "--actuation-delay-ms must be within"),
        (["mc", "--runs", "1", "--actuation", "motors", "--firmware", "real", "--out",
          str(out)], "--firmware real needs --actuation attitude"),
        (["sim", "--land", "--firmware", "real"], "--firmware real needs --through-firmware"),
    ]
    for argv, expected in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and expected in err[0], (argv, err)
    assert not (out / "results.jsonl").exists()


def test_the_verdict_says_why_a_mission_that_came_down_did_not_land(capsys):
    from flightctl.cli import landing_verdict

    assert landing_verdict(LANDING_SUMMARY) == "LANDED on the deck"
    off = {**LANDING_SUMMARY, "landed": False,
           "landing_checks": {"on_deck": False, "stayed": False, "tilt": True}}
    assert landing_verdict(off) == "NOT landed on the deck: came down, but failed on_deck, stayed"
    cut = {**LANDING_SUMMARY, "landed": False, "landing_checks": None}
    assert landing_verdict(cut).startswith("NOT judged")
    aloft = {**LANDING_SUMMARY, "landed": False, "final_phase": "APPROACH"}
    assert landing_verdict(aloft) == "NOT landed (ended in APPROACH)"


def test_a_southern_or_western_origin_after_a_space_is_a_value_everywhere():
    # argparse alone takes "-35.36,149.16,584" for an unknown option: every parser here
    # reads it as --origin's value, written with a space or with "=".
    from flightctl.cli import build_parser
    from sim.__main__ import build_parser as world_parser
    from sim.beacon import build_parser as beacon_parser

    origin = "-35.36,149.16,584"
    cli = build_parser()
    for argv in (["beacon", "monitor", "--listen", "udpin:127.0.0.1:0", "--insecure",
                  "--origin", origin],
                 ["fly", "--uri", "udp://127.0.0.1:1", "--insecure", "--origin", origin],
                 ["align", "--uri", "udp://127.0.0.1:1", "--insecure", "--origin", origin]):
        assert cli.parse_args(argv).origin == origin, argv
    assert beacon_parser().parse_args(["--to", "127.0.0.1:9", "--origin", origin]).origin \
        == origin
    assert world_parser().parse_args(["--beacon-origin", origin]).beacon_origin == origin
    assert cli.parse_args(["sim", "--start", "-0.5,-1e-1,0.3"]).start == (-0.5, -0.1, 0.3)
    assert cli.parse_args(["fly", "--uri", "udp://h:1", "--insecure",
                           f"--origin={origin}"]).origin == origin


def test_world_count_options_are_checked_before_any_world_starts(tmp_path, capsys):
    from sim.__main__ import main as world_main
    from sim.swarm import SwarmLayout, world_argv

    cases = {
        ("--count", "0"): "--count: expected 1-32 worlds, got 0",
        ("--count", "33"): "got 33",
        ("--shared-platform",): "--shared-platform needs --count of 2 or more",
        ("--count", "2", "--mocap", "0"): "--mocap with --count",
        ("--count", "2", "--beacon", "127.0.0.1:9"): "--beacon with --count needs",
        ("--count", "2", "--report", str(tmp_path)): "is a directory",
    }
    for extra, message in cases.items():
        assert world_main(["--port", "0", *extra]) == 2, extra
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, (extra, err)
    layout = SwarmLayout(count=3, base_port=19850, seed=7, start_xy_m=(-1.0, 0.5),
                         shared_platform=True, spacing_m=0.4, report="out/r.json",
                         truth_log=None, fault_control=("127.0.0.1", 9000))
    argv = ["--count", "3", "--port", "19850", "--seed=7", "--beacon", "127.0.0.1:14550",
            "--shared-platform", "--report", "out/r.json", "--scenario", "line"]
    world2 = world_argv(argv, layout, 2)
    assert world2[:2] == ["--scenario", "line"] and "--beacon" not in world2
    assert world2[world2.index("--port") + 1] == "19852"
    assert world2[world2.index("--seed") + 1] == "9"
    assert world2[world2.index("--start") + 1] == "-1.0,1.3"
    assert world2[world2.index("--report") + 1] == "out/r-2.json"
    assert world2[world2.index("--fault-control") + 1] == "127.0.0.1:9002"
    world0 = world_argv(argv, layout, 0)
    assert world0[world0.index("--beacon") + 1] == "127.0.0.1:14550", "world 0 sends the beacon"
