"""``flightctl logs record`` against the SITL through the real cflib udp:// driver (no mocks)."""

from __future__ import annotations

import json
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from flightctl.cli import main
from flightctl.link.logrecord import LOG_MAX_LEN, meta_path_for, record
from flightctl.sitl import Sitl

REPO = Path(__file__).resolve().parents[2]
VARS_ARG = ("stateEstimate.x,stateEstimate.y,stateEstimate.z,stabilizer.roll,stabilizer.pitch,"
            "motor.m1,motor.m2,motor.m3,motor.m4,pm.vbat,gyro.x,gyro.y,gyro.z,acc.z")
VARS = VARS_ARG.split(",")  # the --vars argument as typed
HZ, DURATION_S = 100, 2.0


def read_meta(path: Path) -> dict:
    assert path.read_text().splitlines()[0].startswith("t_fw_s,t_host_s,block,")  # plain CSV
    return json.loads(meta_path_for(path).read_text())


def read_trailer(path: Path) -> dict:
    return read_meta(path)["report"]


def test_record_100hz_2s_clean_link(tmp_path):
    out = tmp_path / "rec.csv"
    with Sitl(["--platform-start", "1000"]) as s:
        report = record(s.uri, VARS, HZ, DURATION_S, out, progress=False,
                        cache_dir=tmp_path / "toc")
        time.sleep(1.3)  # past the firmware's 1 s radio-silence reset: were the blocks deleted?
    assert s.report is not None and s.report["log_resets_by_silence"] == 0
    meta = read_meta(out)
    assert len(meta["blocks"]) >= 2 and len(report.blocks) == len(meta["blocks"])
    assert all(b["bytes"] <= LOG_MAX_LEN for b in meta["blocks"])
    assert sorted(v for b in meta["blocks"] for v in b["vars"]) == sorted(VARS)
    assert {v["name"]: v["type"] for v in meta["vars"]}["motor.m1"] == "uint16_t"
    assert meta["hz"] == 100.0 and meta["start_utc"].endswith("+00:00")
    df = pd.read_csv(out)
    assert list(df.columns) == ["t_fw_s", "t_host_s", "block", *VARS]
    expected_rows = HZ * DURATION_S
    for b in report.blocks:
        rows = df[df["block"] == b.block]
        assert len(rows) == b.received >= 0.9 * expected_rows, b
        assert b.dropped == 0 and b.expected >= 0.9 * expected_rows
        steps = rows["t_fw_s"].diff().dropna().round(3)
        assert (steps == 0.01).all()
        assert rows[b.variables].notna().all().all()
        others = [v for v in VARS if v not in b.variables]
        assert rows[others].isna().all().all()
    vbat = df["pm.vbat"].dropna()
    assert ((vbat > 3.0) & (vbat < 4.3)).all()
    assert report.dropped == 0 and read_trailer(out)["dropped"] == 0
    print(f"\nclean: {[(b.expected, b.received, b.dropped) for b in report.blocks]}")


def test_record_with_20_percent_loss_reports_dropped_samples(tmp_path, capsys):
    out = tmp_path / "lossy.csv"
    with Sitl(["--platform-start", "1000", "--loss", "0.2", "--seed", "3"]) as s:
        code = main(["logs", "record", "--uri", s.uri, "--vars", VARS_ARG, "--hz", "100",
                     "--duration", "2", "--out", str(out), "--no-progress", "--json",
                     "--cache", str(tmp_path / "toc")])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    df = pd.read_csv(out)
    assert report["dropped"] > 0
    for b in report["blocks"]:
        assert b["dropped"] > 0.1 * b["expected"]          # ~20 % lost
        assert abs(b["received"] + b["dropped"] - b["expected"]) <= 5
        assert len(df[df["block"] == b["block"]]) == b["received"]
    print(f"\nloss 0.2: {[(b['expected'], b['received'], b['dropped']) for b in report['blocks']]}")


def test_cli_unknown_variable_exits_2_naming_it(tmp_path, capsys):
    with Sitl(["--platform-start", "1000"]) as s:
        code = main(["logs", "record", "--uri", s.uri, "--vars", "pm.vbat,stateEstimate.zz",
                     "--duration", "1", "--out", str(tmp_path / "x.csv"), "--no-progress",
                     "--no-cache"])
    err = capsys.readouterr().err
    assert code == 2
    assert "'stateEstimate.zz' is not in the log TOC" in err and "stateEstimate.z" in err
    assert not (tmp_path / "x.csv").exists()


def test_cli_human_report_and_mcap_refused(tmp_path, capsys):
    assert main(["logs", "record", "--uri", "udp://127.0.0.1:1", "--vars", "pm.vbat",
                 "--out", str(tmp_path / "x.mcap")]) == 2
    assert "MCAP output is not supported" in capsys.readouterr().err
    with Sitl(["--platform-start", "1000"]) as s:
        code = main(["logs", "record", "--uri", s.uri, "--vars", "pm.vbat,supervisor.info",
                     "--hz", "10", "--duration", "1", "--out", str(tmp_path / "r.csv"),
                     "--no-progress", "--no-cache"])
    out = capsys.readouterr().out
    assert code == 0
    m = re.search(r"block 0 \(6 B\): expected (\d+), received (\d+), dropped 0", out)
    assert m and 10 <= int(m.group(1)) <= 11 and 10 <= int(m.group(2)) <= 12, out
    assert "pm.vbat, supervisor.info" in out and "dropped samples in total: 0" in out


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def test_cli_unreachable_vehicle_exits_1_with_a_clear_message(tmp_path, capsys):
    uri = f"udp://127.0.0.1:{free_udp_port()}"
    code = main(["logs", "record", "--uri", uri, "--vars", "pm.vbat", "--duration", "1",
                 "--out", str(tmp_path / "x.csv"), "--no-progress", "--no-cache",
                 "--timeout", "2"])
    err = capsys.readouterr().err
    assert code == 1 and f"could not connect after 2 attempts: {uri}" in err


@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT to a child process")
def test_ctrl_c_stops_cleanly_and_keeps_a_readable_file(tmp_path):
    out = tmp_path / "int.csv"
    with Sitl(["--platform-start", "1000"]) as s:
        proc = subprocess.Popen(
            [sys.executable, "-m", "flightctl", "logs", "record", "--uri", s.uri, "--vars",
             "pm.vbat,stateEstimate.z", "--out", str(out), "--no-cache", "--json"],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and (not out.exists() or out.stat().st_size < 2000):
            time.sleep(0.05)
        # rows already on disk while it records: flushed at least every 0.1 s
        assert len(pd.read_csv(out)) > 10
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=15)
        time.sleep(1.3)
    assert proc.returncode == 0, stderr
    report = json.loads(stdout)
    assert report["interrupted"] and report["blocks"][0]["received"] > 10
    assert len(pd.read_csv(out)) == report["rows"]
    assert s.report is not None and s.report["log_resets_by_silence"] == 0
