"""The MCAP flight log: round trip, self-description, crash bound, export, show, plot."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from flightctl.cli import main
from flightctl.flightlog.export import export_csv
from flightctl.flightlog.plots import deck_frame, plot_log
from flightctl.flightlog.recorder import (
    FLUSH_EVERY,
    FlightRecorder,
    LogReadError,
    LogWriter,
    load_dataframe,
    open_log,
    read_log,
)
from flightctl.flightlog.report import describe, list_logs
from flightctl.flightlog.schema import COLUMNS, UNITS
from flightctl.loop import TickRecord
from flightctl.types import Command, CommandKind


def _tick(k: int, phase: str = "TRACK") -> TickRecord:
    base = float(k)
    return TickRecord(
        t=k * 0.01, phase=phase, x_est=np.arange(12) + base, meas=np.arange(12) + base + 100,
        telemetry_age_s=0.004, vbat_v=3.9, fix_pos=np.array([1.0, 2.0, 3.0]) + base,
        fix_vel=np.array([4.0, 5.0, 6.0]), fix_t=k * 0.01 - 0.05,
        platform_pos=np.array([7.0, 8.0, 9.0]), platform_vel=np.array([10.0, 11.0, 12.0]),
        platform_age_s=0.05, target_pos=np.array([13.0, 14.0, 15.0]),
        target_vel=np.array([16.0, 17.0, math.nan]), applied="mpc", solver_status="solved",
        iterations=25, solve_ms=0.3, u=np.array([0.1, 0.2, 0.3, 0.4]),
        du=np.array([-0.01, 0.0, 0.01, 0.02]),
        command=Command(CommandKind.MOTORS, motors=(0.5, 0.6, 0.7, 0.8)),
        safety_action="NONE", compute_ms=1.5, lateness_ms=0.2)


def _write(path, n=50, phases=None, close=True, summary=None):
    rec = FlightRecorder(path, {"mode": "lockstep", "scenario": "line"},
                         {"vehicle/test.toml": b"[vehicle]\nname = 'x'\n"})
    for k in range(n):
        rec.record(_tick(k, phases[k] if phases else "TRACK"))
        if k == 10:
            rec.event(k * 0.01, "safety", {"action": "HOLD", "reason": "telemetry_stale_100ms"})
    if close:
        rec.close(summary)
    return rec


def test_every_tick_field_lands_in_its_own_column(tmp_path):
    path = tmp_path / "f.mcap"
    _write(path, n=3)
    _, cols = read_log(path)
    k = 2
    assert cols["est_vz"][k] == 5 + k and cols["meas_r"][k] == 11 + k + 100
    assert cols["fix_x"][k] == 1 + k and cols["fix_vy"][k] == 5.0
    assert cols["fix_t"][k] == pytest.approx(k * 0.01 - 0.05)
    assert cols["platform_vz"][k] == 12.0 and cols["target_y"][k] == 14.0
    assert math.isnan(cols["target_vz"][k]), "NaN must come back as NaN"
    assert cols["cmd_m3"][k] == 0.7 and cols["u4"][k] == 0.4 and cols["du1"][k] == -0.01
    assert cols["cmd"][k] == "motors" and cols["iterations"][k] == 25
    assert cols["vbat_v"][k] == 3.9 and cols["phase"][k] == "TRACK"


def test_the_log_describes_itself_and_writes_strict_json(tmp_path):
    path = tmp_path / "f.mcap"
    _write(path, n=12, summary={"landed": True})
    log = open_log(path)
    h = log.header
    assert h["schema_version"] == 2 and h["mode"] == "lockstep"
    assert set(h["units"]) == set(COLUMNS) == set(h["columns"])
    assert UNITS["est_roll"] == "rad" and UNITS["cmd_thrust_n"] == "N"
    assert {"flightctl", "cflib", "pymavlink", "osqp"} <= set(h["versions"])
    assert "ENU" in h["frames"]
    assert log.attachments["vehicle/test.toml"].startswith(b"[vehicle]")
    assert log.summary == {"landed": True} and log.complete
    assert log.events[0]["reason"] == "telemetry_stale_100ms"
    raw = path.read_bytes()
    assert b"NaN" not in raw and b'"target_vz": null' in raw  # Foxglove needs strict JSON


def test_an_unclosed_log_misses_at_most_one_flush_interval(tmp_path):
    path = tmp_path / "f.mcap"
    rec = _write(path, n=123, close=False)
    log = open_log(path)  # the writer is still open: this is what a kill -9 leaves
    assert not log.complete
    assert 123 - len(log.rows) < FLUSH_EVERY
    assert FLUSH_EVERY * 0.01 <= 0.1, "the crash bound is 0.1 s of ticks"
    rec.close()


def test_a_log_cut_anywhere_reads_its_prefix_or_says_why(tmp_path):
    path = tmp_path / "f.mcap"
    _write(path, n=40)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    seen = []
    for n in range(0, len(data), 97):
        cut.write_bytes(data[:n])
        try:
            log = open_log(cut)
        except LogReadError as exc:
            assert str(cut) in str(exc)
            continue
        t = log.columns()["t"]
        assert np.all(np.diff(t) > 0)
        seen.append(len(t))
    assert seen and seen == sorted(seen) and max(seen) == 40


def test_a_log_damaged_in_the_middle_reads_both_sides_and_says_so(tmp_path):
    """20 flipped bytes in the middle: the reader skips what does not parse and goes on; it
    reports damage, not a crash, and keeps the ticks on both sides."""
    path = tmp_path / "f.mcap"
    _write(path, n=442)
    clean = path.read_bytes()
    bad = tmp_path / "bad.mcap"
    for share in (0.2, 0.35, 0.5, 0.65, 0.8):
        data = bytearray(clean)
        at = int(len(data) * share)
        data[at:at + 20] = bytes(b ^ 0xFF for b in data[at:at + 20])
        bad.write_bytes(bytes(data))
        log = open_log(bad)
        t = log.columns()["t"]
        assert log.condition.startswith("damaged") and not log.truncated, share
        assert len(t) >= 442 - 2 * FLUSH_EVERY, share   # at most a chunk or two of ticks
        assert t[0] == 0.0 and t[-1] == pytest.approx(4.41) and np.all(np.diff(t) > 0)
        assert log.complete                             # its clean close is there too


def test_a_log_cut_before_its_header_says_so(tmp_path):
    path = tmp_path / "f.mcap"
    _write(path, n=5)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:100])
    with pytest.raises(LogReadError, match="cut short before its 'flightctl' header"):
        open_log(cut)
    cut.write_bytes(path.read_bytes()[:-40])
    assert open_log(cut).condition.startswith("cut short")


def test_not_a_log_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "flight.csv"
    bad.write_text("t,phase\n0,TRACK\n")
    with pytest.raises(LogReadError, match="not an MCAP flight log"):
        open_log(bad)
    assert main(["logs", "show", str(bad)]) == 2
    assert str(bad) in capsys.readouterr().err
    assert main(["logs", "show", str(tmp_path / "missing.mcap")]) == 2


def test_export_is_one_csv_row_per_tick_that_pandas_reads(tmp_path):
    path = tmp_path / "f.mcap"
    _write(path, n=77)
    out = tmp_path / "ticks.csv"
    assert main(["logs", "export", str(path), "--csv", str(out)]) == 0
    df = pd.read_csv(out)
    assert len(df) == 77 and list(df.columns) == list(COLUMNS)
    assert df["fix_x"].iloc[5] == 6.0 and df["target_vz"].isna().all()
    direct = load_dataframe(path)
    assert len(direct) == 77 and direct["est_x"].iloc[-1] == 76.0
    assert export_csv(open_log(path), tmp_path / "again.csv") == 77


def test_show_reports_phases_safety_and_overruns(tmp_path, capsys):
    path = tmp_path / "f.mcap"
    phases = ["TAKEOFF"] * 10 + ["APPROACH"] * 20 + ["DESCEND"] * 20
    _write(path, n=50, phases=phases, summary={"landed": False})
    d = describe(open_log(path))
    assert [p["name"] for p in d["phases"]] == ["TAKEOFF", "APPROACH", "DESCEND"]
    assert d["phases"][1]["t_start_s"] == pytest.approx(0.10)
    assert d["safety_events"][0]["action"] == "HOLD" and d["landed"] is False
    assert d["overruns"] == 0 and d["ticks"] == 50
    assert main(["logs", "show", str(path)]) == 0
    text = capsys.readouterr().out
    assert "TAKEOFF@0.00 -> APPROACH@0.10 -> DESCEND@0.30" in text and "NOT landed" in text
    rows = list_logs(tmp_path)
    assert rows[0]["ticks"] == 50 and rows[0]["final_phase"] == "DESCEND"
    assert main(["logs", "list", str(tmp_path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)[0]["file"] == str(path)


def test_deck_frame_rotates_into_the_deck_heading():
    # deck moving north (heading +90 deg); the vehicle 3 cm north and 1 cm west of its centre
    cols = {k: np.array([v]) for k, v in dict(
        est_x=-0.01, est_y=0.03, est_z=0.5, platform_x=0.0, platform_y=0.0, platform_z=0.1,
        platform_vx=0.0, platform_vy=1.0).items()}
    offset, height = deck_frame(cols)
    assert offset[0] == pytest.approx([0.03, 0.01]) and height[0] == pytest.approx(0.4)


def test_plot_writes_the_paper_figures_and_the_landing_closeup(tmp_path):
    path = tmp_path / "f.mcap"
    _write(path, n=60, phases=["APPROACH"] * 30 + ["DESCEND"] * 30,
           summary={"touchdown_offset_m": [0.01, 0.0], "touchdown_source": "ground_truth"})
    files = plot_log(open_log(path), tmp_path / "plots")
    names = {f.name for f in files}
    assert {"path.png", "control.png", "position_error.png", "velocity_error.png",
            "compute_time.png", "landing_closeup.png"} == names
    assert all(f.stat().st_size > 5000 for f in files)
    flat = tmp_path / "g.mcap"
    _write(flat, n=20)
    assert "landing_closeup.png" not in {f.name for f in plot_log(open_log(flat),
                                                                  tmp_path / "p2")}


def test_writer_rejects_nothing_it_cannot_encode(tmp_path):
    with LogWriter(tmp_path / "w.mcap", {"mode": "x", "arr": np.array([1.0, np.inf])}) as w:
        w.write_row({"t": 0.0, "phase": "TRACK", "est_x": np.float32(1.5)})
    h, cols = read_log(tmp_path / "w.mcap")
    assert h["arr"] == [1.0, None] and cols["est_x"][0] == 1.5 and math.isnan(cols["est_y"][0])


def test_the_control_plot_names_what_u_holds():
    # A flight planned on the attitude model logs w = [roll_c, pitch_c, a_z] in u1..u3, a
    # motor-level one motor commands: the plot must say which (names and units).
    from flightctl.flightlog.plots import log_inputs
    from flightctl.plots import ATTITUDE_INPUTS, MOTOR_INPUTS

    flown = {"config": {"actuation": "attitude", "control_model": "attitude"}}
    assert log_inputs(flown) == ATTITUDE_INPUTS
    assert log_inputs({"config": {"actuation": "attitude", "control_model": "motors"}}) \
        == MOTOR_INPUTS
    assert log_inputs({"actuation": "motors", **flown}) == MOTOR_INPUTS     # lock-step log
    assert log_inputs({"actuation": "attitude (simulated firmware)"}) == ATTITUDE_INPUTS
    assert log_inputs({}) == MOTOR_INPUTS
