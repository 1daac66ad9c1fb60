"""`flightctl sim --land --log` writes the same flight log as `fly`, for both lock-step paths."""

from __future__ import annotations

import numpy as np
import pytest

from flightctl.cli import main
from flightctl.flightlog.plots import plot_log
from flightctl.flightlog.recorder import open_log


@pytest.mark.parametrize("extra", [[], ["--through-firmware"]], ids=["motors", "firmware"])
def test_lockstep_landing_log_has_truth_phases_and_summary(tmp_path, capsys, extra):
    log_path = tmp_path / "land.mcap"
    code = main(["sim", "--land", "--scenario", "line", "--noise", "seed", "--log",
                 str(log_path), *extra])
    assert code == 0, capsys.readouterr().out
    log = open_log(log_path)
    cols = log.columns()
    assert log.complete and log.summary["landed"] is True
    assert log.header["mode"] == "lockstep" and "vehicle/crazyflie2.toml" in log.attachments
    assert {"TAKEOFF", "APPROACH", "DESCEND", "LANDED"} <= set(cols["phase"])
    truth = np.column_stack([cols["truth_x"], cols["truth_y"], cols["truth_z"]])
    est = np.column_stack([cols["est_x"], cols["est_y"], cols["est_z"]])
    assert np.all(np.isfinite(truth)), "ground truth on every tick"
    # the estimate (seed noise, latency-compensated) tracks the truth but is not a copy of it
    err = np.linalg.norm(est - truth, axis=1)
    assert 0.0 < float(np.median(err)) < 0.05
    assert "landing_closeup.png" in {f.name for f in plot_log(log, tmp_path / "plots")}
    # the one-page report, both formats; the page's phases are the log's
    assert main(["logs", "report", str(log_path)]) == 0
    png = tmp_path / "land_report.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 50_000
    pdf = tmp_path / "page.pdf"
    assert main(["logs", "report", str(log_path), "--out", str(pdf)]) == 0
    assert pdf.read_bytes()[:5] == b"%PDF-"
    capsys.readouterr()
    assert main(["logs", "report", str(log_path), "--out", str(tmp_path / "p.jpg")]) == 2
    assert "as .png or .pdf" in capsys.readouterr().err


def test_a_report_of_a_flight_that_never_started_is_refused_in_one_line(tmp_path, capsys):
    from flightctl.fly import write_stopped_log
    from flightctl.progress import ConnectSteps

    steps = ConnectSteps(quiet=True)
    steps.begin("link", "connecting to udp://127.0.0.1:9")
    log_path = tmp_path / "stopped.mcap"
    write_stopped_log(log_path, steps, KeyboardInterrupt(), {"uri": "udp://127.0.0.1:9"})
    assert open_log(log_path).summary["stopped_at"] == "link"
    assert main(["logs", "report", str(log_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no ticks to report" in err[0]
